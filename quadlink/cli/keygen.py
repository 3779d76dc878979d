"""`quadlink keygen FILE`: write a random 32-byte MAVLink 2 signing key (mode 0600)."""
from __future__ import annotations


def add_parser(sub):
    p = sub.add_parser(
        "keygen", help="write a random MAVLink 2 signing key file",
        description="Write a random 32-byte MAVLink 2 signing key to FILE with mode 0600. "
                    "The vehicle and the companion read it with --signing-key FILE. "
                    "Key files may also hold 64 hex digits or a passphrase (hashed with "
                    "SHA-256 as MAVProxy's `signing setup PASSPHRASE` does).")
    p.add_argument("file", metavar="FILE", help="where to write the key")
    p.add_argument("--force", action="store_true",
                   help="replace FILE if it exists (the old key is lost)")
    p.add_argument("--hex", action="store_true",
                   help="write 64 hex digits and a newline instead of 32 raw bytes")
    p.set_defaults(func=run)


def run(args) -> int:
    from quadlink.mavlink.signing import write_key_file
    path = write_key_file(args.file, force=args.force, as_hex=args.hex)
    form = "64 hex digits" if args.hex else "32 raw bytes"
    print(f"wrote a new signing key to {path} ({form}, mode 0600)")
    return 0
