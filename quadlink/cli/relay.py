"""`quadlink relay`: a fault-injecting UDP relay between a companion and a vehicle.

The relay forwards bytes and so is transparent to MAVLink 2 signing; it sends no MAVLink of
its own (no STATUSTEXT). `--signing-key` only verifies: with it, the companion side binds
to (and follows a move of) a sender whose HEARTBEAT is correctly signed.
"""
from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time

from quadlink.base.config import ConfigError

_FACE = {"both": ("to_vehicle", "to_companion"), "to-vehicle": ("to_vehicle",),
         "to-companion": ("to_companion",)}


def _arg(parse):
    """Turn a ConfigError from a parser into an argparse error naming the flag (exit 2)."""
    def convert(text):
        try:
            return parse(text)
        except ConfigError as e:
            raise argparse.ArgumentTypeError(str(e)) from None
    convert.__name__ = parse.__name__
    return convert


def _probability(text):
    try:
        value = float(text)
    except ValueError:
        raise ConfigError(f"{text!r} is not a number; give a probability in [0, 1], e.g. 0.05") from None
    if not 0.0 <= value <= 1.0:
        raise ConfigError(f"{text} is outside [0, 1]; give a probability, e.g. 0.05 for 5 %")
    return value


def _finite_non_negative(text, unit: str, symbol: str, example: str):
    try:
        value = float(text)
    except ValueError:
        raise ConfigError(f"{text!r} is not a number of {unit}{example}") from None
    if not (value >= 0.0) or value == float("inf"):
        raise ConfigError(f"{text} {symbol}: must be a finite number of {unit} >= 0{example}")
    return value


def _milliseconds(text):
    return _finite_non_negative(text, "milliseconds", "ms", ", e.g. 20")


def _seconds(text):
    return _finite_non_negative(text, "seconds", "s", "")


def _seed(text):
    try:
        return int(text, 10)
    except ValueError:
        raise ConfigError(f"{text!r} is not an integer seed, e.g. 42") from None


def _listen(text):
    from quadlink.mavlink.relay import parse_hostport
    return parse_hostport(text, "address", allow_port_zero=True)


def _to(text):
    from quadlink.mavlink.relay import parse_hostport
    return parse_hostport(text, "address")


def _key(text):
    from quadlink.mavlink.signing import load_key
    return load_key(text)


def _outage(text):
    from quadlink.mavlink.relay import parse_outage
    return parse_outage(text, "window")


def add_parser(sub):
    p = sub.add_parser(
        "relay", help="fault-injecting UDP relay between a companion and a vehicle",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Forward UDP datagrams between a companion and a vehicle, injecting loss, "
                    "delay, jitter, duplication, reordering and outages.",
        epilog="The first sender to --listen is the companion (with --signing-key: the first "
               "whose HEARTBEAT is signed);\nothers are ignored, and a move is followed only after "
               "1 s of quiet and a heartbeat from the new\naddress. Point the companion at the "
               "relay (e.g. udpout:127.0.0.1:PORT) and the relay at the\nvehicle's API port with "
               "--to. Faults "
               "are drawn independently per direction\nfrom --seed. Progress goes to stderr; "
               "Ctrl-C prints the counters and exits 0.\n\n"
               "example:\n  quadlink relay --listen 127.0.0.1:14541 --to 127.0.0.1:14580 "
               "--loss 0.05 --delay 20 --jitter 5 --outage 10:12")
    p.add_argument("--listen", required=True, type=_arg(_listen), metavar="HOST:PORT",
                   help="address the companion sends to (port 0: let the OS choose)")
    p.add_argument("--to", required=True, type=_arg(_to), metavar="HOST:PORT",
                   help="the vehicle's address")
    p.add_argument("--loss", type=_arg(_probability), default=0.0, metavar="P",
                   help="drop each datagram with probability P (default 0)")
    p.add_argument("--delay", type=_arg(_milliseconds), default=0.0, metavar="MS",
                   help="add MS milliseconds of one-way delay (default 0)")
    p.add_argument("--jitter", type=_arg(_milliseconds), default=0.0, metavar="MS",
                   help="vary the delay uniformly by +-MS, never below 0 (default 0)")
    p.add_argument("--duplicate", type=_arg(_probability), default=0.0, metavar="P",
                   help="send a datagram twice with probability P (default 0)")
    p.add_argument("--reorder", type=_arg(_probability), default=0.0, metavar="P",
                   help="swap a datagram with the next one with probability P (default 0)")
    p.add_argument("--reorder-hold", type=_arg(_milliseconds), default=50.0, metavar="MS",
                   help="longest a datagram waits for its swap partner (default 50)")
    p.add_argument("--outage", type=_arg(_outage), action="extend", nargs="+", default=[],
                   metavar="T0:T1", help="drop everything from T0 to T1 seconds after start "
                                         "(several windows allowed)")
    p.add_argument("--faults", choices=tuple(_FACE), default="both",
                   help="which direction(s) the faults apply to (default both)")
    p.add_argument("--signing-key", type=_arg(_key), default=None, metavar="FILE",
                   help="verify the companion's heartbeats with this MAVLink 2 signing key: only "
                        "a signed heartbeat binds the companion side or moves it to a new "
                        "address (nothing is signed or altered)")
    p.add_argument("--seed", type=_arg(_seed), default=None, metavar="N",
                   help="seed of the fault RNG (default: random, printed at start)")
    p.add_argument("--stats-interval", type=_arg(_seconds), default=1.0, metavar="S",
                   help="seconds between progress lines on stderr; 0 for none (default 1)")
    p.add_argument("--duration", type=_arg(_seconds), default=None, metavar="S",
                   help="stop by itself after S seconds (default: run until Ctrl-C)")
    p.add_argument("--json", action="store_true", help="print the final counters as one JSON object")
    p.set_defaults(func=run)


def build_config(args):
    from quadlink.mavlink.relay import FaultSpec, RelayConfig
    try:
        faults = FaultSpec(loss=args.loss, delay_ms=args.delay, jitter_ms=args.jitter,
                           duplicate=args.duplicate, reorder=args.reorder,
                           reorder_hold_ms=args.reorder_hold, outages_s=tuple(args.outage))
    except ConfigError as e:                # argparse already checked each value
        raise ConfigError(f"faults: {e}") from None
    return RelayConfig.symmetric(args.listen, args.to, faults, directions=_FACE[args.faults],
                                 seed=args.seed, signing_key=args.signing_key)


def _describe(spec) -> str:
    parts = []
    if spec.loss:
        parts.append(f"loss {spec.loss:g}")
    if spec.delay_ms or spec.jitter_ms:
        parts.append(f"delay {spec.delay_ms:g}+-{spec.jitter_ms:g} ms")
    if spec.duplicate:
        parts.append(f"duplicate {spec.duplicate:g}")
    if spec.reorder:
        parts.append(f"reorder {spec.reorder:g} (hold {spec.reorder_hold_ms:g} ms)")
    for t0, t1 in spec.outages_s:
        parts.append(f"outage {t0:g}-{t1:g} s")
    return ", ".join(parts) or "none"


def run(args) -> int:
    from quadlink.mavlink.relay import Relay, RelayError
    cfg = build_config(args)
    relay = Relay(cfg)
    try:
        relay.start()
    except RelayError as e:
        flag = "--listen" if e.which == "listen" else "--to"
        raise ConfigError(f"{flag}: {e}") from None

    stop = threading.Event()
    in_main = threading.current_thread() is threading.main_thread()   # signals: main thread only
    if in_main:
        prev_term = signal.signal(signal.SIGTERM, lambda *_: stop.set())
        prev_int = signal.getsignal(signal.SIGINT)
    err = sys.stderr
    live = err.isatty()
    lhost, lport = relay.listen_address
    print(f"quadlink relay: companion -> {lhost}:{lport} -> {cfg.to[0]}:{cfg.to[1]} (vehicle), "
          f"seed {relay.seed}", file=err, flush=True)
    print(f"  faults to vehicle: {_describe(cfg.to_vehicle)}; to companion: "
          f"{_describe(cfg.to_companion)}. Ctrl-C to stop.", file=err, flush=True)
    interval = args.stats_interval or None
    status = 0
    t_end = None if args.duration is None else time.monotonic() + args.duration
    try:
        while not stop.is_set():
            step = interval or 0.5
            if t_end is not None:
                step = min(step, max(0.0, t_end - time.monotonic()))
            stop.wait(step)
            if not relay.running:
                break
            for text, _level in relay.pop_notices():
                print(f"quadlink relay: {text}", file=err, flush=True)
            if interval:
                line = relay.stats().progress_line()
                print(("\r" + line) if live else line, end="" if live else "\n", file=err, flush=True)
            if t_end is not None and time.monotonic() >= t_end:
                break
    except KeyboardInterrupt:
        pass
    finally:
        if in_main:
            signal.signal(signal.SIGTERM, prev_term)
            signal.signal(signal.SIGINT, signal.SIG_IGN)   # a second Ctrl-C must not cut the summary
        try:
            if live and interval:
                print(file=err)
            try:
                final = relay.stop()
            except RuntimeError as e:
                print(f"quadlink relay: error: {e}", file=err)
                final, status = relay.stats(), 1
            print(json.dumps(final.as_dict()) if args.json else final.summary(), flush=True)
        finally:
            if in_main:
                signal.signal(signal.SIGINT, prev_int)
    return status
