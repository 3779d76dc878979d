"""Human-readable tables of flight metrics (simulate, compare, fly, demo)."""
from __future__ import annotations


def _mm(v):
    return "-" if v is None else f"{1000.0 * v:9.2f}"


def _num(v, fmt="{:9.3f}"):
    return "-" if v is None else fmt.format(v)


def _est(e: dict | None, key: str):
    if not e or not e.get(key):
        return "-"
    return "[" + " ".join(f"{v:.3g}" for v in e[key][:3]) + "]"


HEADER = (f"{'controller':<10} {'scenario':<23} {'switch':<6} {'steady RMS':>10} {'steady max':>10} "
          f"{'RMS':>9} {'chatter':>9} {'effort':>8} {'rho_pos est':<22} {'div':<4} {'wall':>6}")
UNITS = (f"{'':<10} {'':<23} {'':<6} {'[mm]':>10} {'[mm]':>10} {'[mm]':>9} {'[N m/s]':>9} "
         f"{'[N m]':>8} {'(truth kf/m)':<22} {'':<4} {'[s]':>6}")


def row(m: dict) -> str:
    truth = (m.get("true_drag_over_inertia") or {}).get("position")
    est = _est(m.get("estimates"), "rho")
    if est != "-" and truth:
        est += f" ({truth[0]:.3g})"
    return (f"{m['controller']:<10} {m['scenario']:<23} {str(m.get('switch') or '-'):<6} "
            f"{_mm(m['steady_rms_error_m']):>10} {_mm(m['steady_max_error_m']):>10} "
            f"{_mm(m['rms_error_m']):>9} {_num(m['chattering'], '{:9.3g}'):>9} "
            f"{_num(m['effort'], '{:8.3g}'):>8} {est:<22} {'YES' if m['diverged'] else 'no':<4} "
            f"{m.get('wall_s', 0.0):6.2f}")


def table(results: list[dict]) -> str:
    return "\n".join([HEADER, UNITS] + [row(m) for m in results])
