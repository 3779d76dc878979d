"""A flight scored against the simulator's ground truth as the autopilot logged it
(`quadlink score`; docs/companion.md, "Scoring against the autopilot's own log"): read.py
(either kind of log), track.py (a truth track and its errors), ulog.py (PX4's .ulg, read with
pyulog), dataflash.py (ArduPilot's .BIN, read with pymavlink's DFReader), align.py (the truth
at each flight row's boot-clock stamp, in the estimate's frame) and metrics.py (the
truth-scored figures, shared with the live truth of quadlink.companion.truth). Reads files;
never talks to a vehicle."""
