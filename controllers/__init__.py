"""The paper's control laws and baselines beside them (PX4-style PID, geometric SE(3)), behind one
interface.

    REGISTRY[name] = (ControllerClass, GainsClass)
    make_controller(name, model, gains=None)

Every controller: `__init__(model: ModelParams, gains)`, `update(state, reference, dt) ->
Command`, `reset()`, `status` (a frozen ControllerStatus). Gains defaults equal
configs/controllers.toml (a test checks it).
"""
from __future__ import annotations

from .absmc import ABSMC, ABSMCExt, AbsmcExtGains, AbsmcGains
from .absmc_bias import ABSMCBias, AbsmcBiasGains
from .absmc_robust import ABSMCRobust, AbsmcRobustGains
from .bsc import BSC, BscGains
from .params import ModelParams
from .pid import PID, PidGains
from .l1_se3 import L1SE3, L1Se3Gains
from .se3 import SE3, Se3Gains

REGISTRY = {
    "bsc": (BSC, BscGains),
    "absmc": (ABSMC, AbsmcGains),
    "absmc-ext": (ABSMCExt, AbsmcExtGains),
    "absmc-bias": (ABSMCBias, AbsmcBiasGains),  # not the paper's: absmc-ext plus bias estimates
    "pid": (PID, PidGains),
    "se3": (SE3, Se3Gains),  # not the paper's: Lee et al.'s geometric control, a baseline
    "l1-se3": (L1SE3, L1Se3Gains),  # not the paper's: L1 adaptive augmentation of se3
    "absmc-robust": (ABSMCRobust, AbsmcRobustGains),  # absmc-ext, sigma-modified gain law
}
NAMES = tuple(REGISTRY)
# The compiled laws of the registry, each once, in registry order: the offline engine knows a
# law by its position here (quadlink/offline/engine.py builds its dispatch from this tuple).
# Taken once, at import, so that a later change to REGISTRY cannot renumber them under code
# already compiled; the compiled-code cache is stamped with this file (controllers/jit.py).
LAWS = tuple(dict.fromkeys(cls._law for cls, _ in REGISTRY.values()))


def make_controller(name: str, model: ModelParams, gains=None):
    """A controller by registry name, with `gains` or its defaults."""
    try:
        cls, gains_cls = REGISTRY[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown controller {name!r}; valid names: {', '.join(NAMES)}") from None
    return cls(model, gains_cls() if gains is None else gains)


__all__ = ["REGISTRY", "NAMES", "LAWS", "make_controller", "ModelParams", "BSC", "BscGains", "ABSMC",
           "AbsmcGains", "ABSMCExt", "AbsmcExtGains", "ABSMCBias", "AbsmcBiasGains", "PID",
           "PidGains", "SE3", "Se3Gains", "L1SE3",
           "L1Se3Gains", "ABSMCRobust", "AbsmcRobustGains"]
