"""Human-readable tables of flight metrics (simulate, compare, fly, demo)."""
from __future__ import annotations


def _mm(v):
    return "-" if v is None else f"{1000.0 * v:9.2f}"


def _num(v, fmt="{:9.3f}"):
    return "-" if v is None else fmt.format(v)


def _est(e: dict | None, key: str, bounds=None):
    """The first three values; a '*' marks one that sits on its projection bound."""
    from quadlink.base.metrics import at_bound
    if not e or not e.get(key):
        return "-"
    marks = ["*" if bounds and at_bound(v, b) else "" for v, b in zip(e[key][:3], bounds or [()] * 3)]
    return "[" + " ".join(f"{v:.3g}{mk}" for v, mk in zip(e[key][:3], marks)) + "]"


HEADER = (f"{'controller':<12} {'scenario':<23} {'switch':<6} {'steady RMS':>10} {'steady max':>10} "
          f"{'RMS':>9} {'chatter':>9} {'effort':>8} {'rho_pos est':<25} {'div':<4} {'wall':>6}")
UNITS = (f"{'':<12} {'':<23} {'':<6} {'[mm]':>10} {'[mm]':>10} {'[mm]':>9} {'[N m/s]':>9} "
         f"{'[N m]':>8} {'(truth kf/m)':<25} {'':<4} {'[s]':>6}")


def row(m: dict) -> str:
    truth = (m.get("true_drag_over_inertia") or {}).get("position")
    est = _est(m.get("estimates"), "rho", (m.get("estimate_bounds") or {}).get("rho"))
    if est != "-" and truth:
        est += f" ({truth[0]:.3g})"
    return (f"{m['controller']:<12} {m['scenario']:<23} {str(m.get('switch') or '-'):<6} "
            f"{_mm(m['steady_rms_error_m']):>10} {_mm(m['steady_max_error_m']):>10} "
            f"{_mm(m['rms_error_m']):>9} {_num(m['chattering'], '{:9.3g}'):>9} "
            f"{_num(m['effort'], '{:8.3g}'):>8} {est:<25} {'YES' if m['diverged'] else 'no':<4} "
            f"{m.get('wall_s', 0.0):6.2f}")


def table(results: list[dict]) -> str:
    rows = [row(m) for m in results]
    lines = [HEADER, UNITS] + rows
    if any("*" in r for r in rows):
        lines.append(bound_note(results))
    return "\n".join(lines)


def bound_note(results: list[dict]) -> str:
    """What a '*' in the rho_pos column means, with the bounds of the rows that have one."""
    spans = sorted({tuple(b[0]) for m in results
                    for b in [(m.get("estimate_bounds") or {}).get("rho")] if b})
    where = ", ".join(f"[{lo:g}, {hi:g}]" for lo, hi in spans)
    return (f"* the estimate sits on its projection bound (rho_pos in {where} 1/s): the bound, "
            f"not a learnt value")


def sent_note(m: dict) -> str | None:
    """Under rate or attitude setpoints a flight's chatter and effort columns are empty: the
    law's moments were never sent. This line says what was, with units."""
    sent = m.get("sent")
    if not sent:
        return None
    g = "{:.3g}".format
    level = sent["setpoint"]
    if level == "position":
        return (f"position setpoints: the autopilot's own position controller flew the reference "
                f"({m['controller']} ran beside it, not sent); the chatter and effort columns are "
                f"that law's, never sent.")
    if level == "rates":
        what = (f"body rates: chatter {_num(sent['rate_chatter_rad_s2'], '{:.3g}')} rad/s^2, "
                f"RMS {_num(sent['rate_effort_rad_s'], '{:.3g}')} rad/s")
    else:
        what = (f"attitude: chatter {_num(sent['attitude_chatter_rad_s'], '{:.3g}')} rad/s, "
                f"RMS {_num(sent['attitude_effort_rad'], '{:.3g}')} rad")
    law = m.get("law_chattering_nm_s"), m.get("law_effort_nm")
    law_text = "" if law[0] is None else f" (the law's internal, not sent: {g(law[0])} N m/s, {g(law[1])} N m)"
    word = "rate" if level == "rates" else level
    return (f"{m['controller']} sent {word} setpoints; over the steady window their {what}, thrust "
            f"T chatter {_num(sent['thrust_chatter_1_s'], '{:.3g}')} 1/s.\nThe chatter and effort "
            f"columns are body moments, which {word} setpoints do not carry{law_text}.")


def truth_note(m: dict) -> str | None:
    """A flight judged against a simulator's ground truth: which figures are which."""
    tr = m.get("truth")
    if not tr or not tr.get("source") or not tr.get("samples"):
        return None  # none came: the console has said so once
    if m.get("truth_steady_rms_m") is None:
        return (f"the flight's steady RMS and max are on the autopilot's estimate (no ground truth "
                f"over the steady window: {tr['samples']} {tr['source']} samples)")
    off = [v + 0.0 for v in (m.get("truth_origin_offset_m") or [0.0, 0.0, 0.0])]  # no "-0.000"
    return (f"the flight's steady RMS and max are on the autopilot's estimate; on the simulator's "
            f"ground truth ({tr['source']}, {tr['samples']} samples): steady RMS "
            f"{_mm(m['truth_steady_rms_m']).strip()} mm, max {_mm(m['truth_steady_max_m']).strip()} mm;\n"
            f"estimate vs truth {_mm(m['estimate_vs_truth_rms_m']).strip()} mm RMS (origin offset "
            f"({off[0]:.3f}, {off[1]:.3f}, {off[2]:.3f}) m NWU from {tr['origin_from']}, removed)")
