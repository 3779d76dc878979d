"""Identification: the fits of `quadlink identify` (fits.py, pure numpy) and the vehicle profile
they make (profile.py). No I/O beyond reading and writing the profile's TOML."""
