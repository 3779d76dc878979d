"""A truth log of either kind, told apart by its first bytes (not its name)."""
from __future__ import annotations

from pathlib import Path

from quadlink.truth import dataflash, ulog
from quadlink.truth.track import TruthLogError, TruthTrack


def read_truth(path: Path | str) -> TruthTrack:
    path = Path(path)
    if not path.is_file():
        raise TruthLogError(f"--truth {path}: no such file: give the autopilot's own log of the "
                            f"flight (PX4: a .ulg under the build's rootfs/log/; ArduPilot SITL: "
                            f"a .BIN under logs/)")
    with path.open("rb") as f:
        head = f.read(16)
    if ulog.is_ulog(head):
        return ulog.read_ulog(path)
    if dataflash.is_dataflash(head):
        return dataflash.read_dataflash(path)
    raise TruthLogError(f"--truth {path}: neither a PX4 ULog (.ulg) nor an ArduPilot dataflash "
                        f"log (.BIN) (a .tlog is MAVLink telemetry, not the autopilot's log): "
                        f"give the log the autopilot wrote")
