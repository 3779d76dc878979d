"""quadlink: a MAVLink flight-control companion for the paper's nonlinear controllers."""

__version__ = "0.1.0"
