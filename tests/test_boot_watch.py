"""quadlink.mavlink.boot.BootWatch, fed decoded messages and `now`: an autopilot restart is
named, nothing after it is believed, and reordering, silence and the uint32 wrap are not
mistaken for one."""
from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink2

from quadlink.mavlink.boot import BootWatch

_CODEC = {(s, c): mavlink2.MAVLink(None, srcSystem=s, srcComponent=c) for s in (1, 2) for c in (1, 100)}


def decoded(msg, sysid=1, compid=1):
    c = _CODEC[(sysid, compid)]
    return c.decode(bytearray(msg.pack(c)))


def att(t_ms, sysid=1, compid=1):
    return decoded(mavlink2.MAVLink_attitude_message(t_ms, 0, 0, 0, 0, 0, 0), sysid, compid)


def hb(armed=True):
    return decoded(mavlink2.MAVLink_heartbeat_message(2, 12, 129 if armed else 1, 6 << 16, 4, 3))


def test_a_steady_stream_passes_untouched_with_reordering_inside_the_window():
    w = BootWatch(1)
    msgs = [att(1000), att(1010), hb(), att(1005), att(1020)]     # 1005 is a reordered one
    out = []
    for k, m in enumerate(msgs):
        out += w.feed(m, 0.01 * k)
    assert out == msgs and w.restart is None


def test_a_clock_back_beyond_the_window_is_a_restart_and_nothing_after_is_believed():
    w = BootWatch(1)
    assert w.feed(att(12_345), 0.0)
    assert w.feed(att(12_355), 0.01)
    assert w.feed(att(40), 0.02) == []
    r = w.restart
    assert (r.before_ms, r.after_ms, r.message_type) == (12_355, 40, "ATTITUDE")
    assert "restarted" in r.reason and "12.355 s" in r.reason
    assert w.feed(att(50), 0.03) == [] and w.feed(hb(), 0.04) == []
    assert w.feed(att(12_400), 0.05) == []           # latched: even a later-looking sample
    assert w.dropped == 4
    other = att(7, sysid=2)
    assert w.feed(other, 0.06) == [other]            # other systems are not its business


def test_the_first_heartbeat_after_a_silence_waits_for_the_clock():
    w = BootWatch(1)
    w.feed(att(20_000), 0.0)
    rebooted = hb(armed=False)
    assert w.feed(rebooted, 0.6) == []               # held: is this the same boot?
    assert w.feed(att(3), 0.61) == [] and w.restart is not None
    assert w.restart.silence_s >= 0.59


def test_a_held_heartbeat_is_released_in_order_when_the_clock_goes_on():
    w = BootWatch(1)
    w.feed(att(20_000), 0.0)
    h, a = hb(), att(20_700)
    assert w.feed(h, 0.7) == []
    assert w.feed(a, 0.71) == [h, a] and w.restart is None


def test_after_a_silence_even_a_small_step_back_is_a_restart():
    # A vehicle that had only been up 0.8 s: inside the reorder window, but after a silence.
    w = BootWatch(1)
    w.feed(att(800), 0.0)
    assert w.feed(att(100), 0.5) == [] and w.restart.before_ms == 800


def test_a_held_heartbeat_is_not_held_for_ever():
    w = BootWatch(1, hold_max_s=1.0)
    w.feed(att(5_000), 0.0)
    h1 = hb()
    assert w.feed(h1, 0.5) == []
    ack = decoded(mavlink2.MAVLink_command_ack_message(400, 0, 0, 0, 245, 191))
    assert w.feed(ack, 0.9) == [ack]                 # untimed, not a heartbeat: passes
    h2 = hb()
    assert w.feed(h2, 1.6) == [h1, h2]               # the hold expired


def test_the_uint32_wrap_is_not_a_restart():
    w = BootWatch(1)
    top = (1 << 32) - 30
    assert w.feed(att(top), 0.0)
    assert w.feed(att(5), 0.04) and w.restart is None
    assert w.feed(att(top + 10), 0.05) and w.restart is None      # a straggler from before
    assert w.feed(att(25), 0.06) and w.restart is None
    assert w.feed(att(10), 0.07) and w.restart is None
    assert w.feed(att(1_000_000), 0.08) and w.feed(att(50), 0.09) == [] and w.restart is not None


def test_another_component_of_the_system_has_its_own_clock():
    w = BootWatch(1, 1)
    assert w.feed(att(30_000), 0.0)
    camera = att(5, compid=100)                      # a camera booted later: not a restart
    assert w.feed(camera, 0.01) == [camera] and w.restart is None
    assert w.feed(att(30_010), 0.02) and w.restart is None
    assert w.feed(att(3), 0.03) == [] and w.restart is not None
    assert w.feed(att(6, compid=100), 0.04) == []    # and nothing of the system after it


def test_a_setpoint_echo_with_an_old_stamp_is_not_a_restart():
    # PX4 flying rate setpoints repeats its last attitude setpoint's time in ATTITUDE_TARGET
    w = BootWatch(1)
    assert w.feed(att(46_780), 0.0)
    echo = decoded(mavlink2.MAVLink_attitude_target_message(45_684, 0, [1, 0, 0, 0], 0, 0, 0, 0.5))
    assert w.feed(echo, 0.01) == [echo] and w.restart is None
    assert w.feed(att(46_790), 0.02) and w.restart is None
