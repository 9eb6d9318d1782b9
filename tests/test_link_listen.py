"""The host listens to the robot (protocol v2 status and limits frames) and the authenticated mode,
on the emulator: the start of a session (an epoch echoed, the robot file's limits, the same
authentication mode), the faults that stop a running session (a foreign epoch, rising stale or
rejected counts, a robot that obeys nothing), forged, replayed and cut MACs, and link keys."""

import itertools
import os
import re
from pathlib import Path

import numpy as np
import pytest

from fishlab.config import ParameterError
from fishlab.hardware import firmware as fw
from fishlab.hardware.camera import SyntheticCamera
from fishlab.hardware.emulator import RealClock, RobotEmulator, SimClock
from fishlab.hardware.link import (
    MAC_LEN,
    Command,
    FrameDecoder,
    RobotLimits,
    RobotLink,
    SessionStart,
    Status,
    StatusMonitor,
    cobs_decode,
    cobs_encode,
    configured_key_file,
    crc16_ccitt_false,
    encode_command,
    encode_limits,
    encode_status,
    frame_mac,
    load_key,
    new_key_file,
    stop_command,
)
from fishlab.hardware.live import LiveConfig, Session
from fishlab.params import RobotParams
from fishlab.sessionlog import read_session, read_status

KEY = fw.TEST_KEY
OTHER_KEY = bytes(range(100, 132))


def _inject(emu, data: bytes) -> None:
    """Bytes from another transmitter on the channel: they reach the robot as the host's do."""
    fd = os.open(emu.port, os.O_WRONLY | os.O_NOCTTY)
    try:
        os.write(fd, data)
    finally:
        os.close(fd)


class InjectAt:
    """The emulator's camera; at frame ``at`` calls ``action(emulator, session)`` (then the session
    reads on)."""

    def __init__(self, emulator, at: int, action, session):
        self.emulator, self.base, self.calibration = emulator, emulator.camera, emulator.camera.calibration
        self.at, self.action, self.k, self.session = at, action, 0, session

    def read(self):
        if self.k == self.at:
            self.action(self.emulator, self.session)
            self.emulator.poll(timeout=0.05)  # the robot takes the bytes at this session time
        self.k += 1
        return self.base.read()


def _session(tmp_path, **kwargs):
    kwargs.setdefault("log_root", tmp_path)
    kwargs.setdefault("key", None)
    return Session("pid", **kwargs)


# --- the start of a session ------------------------------------------------------------------------
def test_a_session_starts_with_the_robots_answer_and_logs_it(tmp_path):
    session = _session(tmp_path)
    result = session.run(3.0)
    assert result.reason == "completed"
    start = result.start
    assert isinstance(start, SessionStart) and start.status.epoch == start.epoch
    assert start.status.fingerprint == RobotLimits.from_robot(session.robot).fingerprint
    assert start.limits is not None and start.limits.limits == RobotLimits.from_robot(session.robot)
    emu = session.emulator
    assert [e.reason for e in emu.servo_log].count("command") == result.sent - 0 >= 2
    status = read_status(result.log_dir)
    assert status["t"][0] == 0.0 and status["epoch"][-1] == start.epoch  # the handshake's answer, logged
    assert np.all(status["fingerprint"] == start.status.fingerprint) and np.all(status["authenticated"] == 0)
    header, _ = read_session(result.log_dir)
    assert header["link"]["epoch"] == start.epoch and header["link"]["authenticated"] is False
    assert header["link"]["robot_limits"]["amp_max"] == 6981


def test_a_robot_built_with_other_limits_is_refused_naming_them(tmp_path):
    """Firmware built from another robot file: the host says which limits differ and sends no
    fin command (the real-time path, as with hardware, against an emulator in this process)."""
    other = RobotParams.paper().with_overrides({"fin_beat.amplitude_max_deg": 30.0,
                                                "fin_beat.zeta_max": 3.0})  # fmt: skip
    with RobotEmulator(other, RealClock()).start() as emu:
        camera = SyntheticCamera()
        session = Session("pid", port=emu.port, camera=camera, log_root=tmp_path, key=None)
        result = session.run(5.0)
        assert result.reason.startswith("robot limits differ: its firmware was built from other limits than ")
        assert "amp_max 5236 on the robot, 6981 here (1e-4 rad)" in result.reason
        assert "zeta_max 30000 on the robot, 35000 here (1e-4)" in result.reason
        assert "no command sent" in result.reason
        assert emu.firmware.status()["accepted"] >= 1
        assert not [e for e in emu.servo_log if e.reason == "command"]
        assert result.sent == 0 and result.t == []


def test_a_silent_robot_is_refused_before_any_command(tmp_path):
    with RobotEmulator(clock=RealClock()).start() as emu:
        emu._transmit = lambda frame: None  # its radio sends nothing
        session = Session("pid", port=emu.port, camera=SyntheticCamera(), log_root=tmp_path, key=None)
        result = session.run(3.0)
        assert result.reason.startswith("robot silent: no status frame within 1 s of the session's first")
        assert result.sent == 0 and not [e for e in emu.servo_log if e.reason == "command"]


# --- faults during a session -----------------------------------------------------------------------
def _run_with(tmp_path, action, at=90, duration=8.0, **kwargs):
    """A PID session on the simulated clock; ``action(emulator, session)`` at frame ``at`` (3 s)."""
    holder = {}
    session = _session(tmp_path, camera=lambda emu: InjectAt(emu, at, action, holder["session"]), **kwargs)
    holder["session"] = session
    return session, session.run(duration)


def test_a_foreign_epoch_in_the_status_stops_the_session(tmp_path):
    """Another transmitter's frame (a CRC-valid stop of another epoch, 3 s in): the robot follows
    that epoch; its next status frame says so and the session stops naming both epochs."""
    foreign = 0x0BADF00D
    inject = lambda emu, _: _inject(emu, encode_command(stop_command(7, foreign)))  # noqa: E731
    session, result = _run_with(tmp_path, inject)
    epoch = result.start.epoch
    assert result.reason.startswith("foreign epoch: the robot's status at t = ")
    assert f"epoch {foreign:#010x} (another transmitter took the robot)" in result.reason
    assert f"not this session's {epoch:#010x}" in result.reason
    assert 3.0 <= result.t[-1] <= 3.0 + 0.25 + 2 / 30  # the next status frame (4 Hz)
    assert session.emulator.firmware.status()["epoch"] == foreign


def test_a_rising_stale_count_stops_the_session(tmp_path):
    """A replay of the session's own first frame (its handshake stop): the robot counts it stale."""
    def replay(emu, session):
        _inject(emu, encode_command(stop_command(0, session.result.start.epoch)))

    _, result = _run_with(tmp_path, replay)
    assert result.reason.startswith("stale frames: the robot's stale count rose by 1 (0 -> 1)")
    assert 3.0 <= result.t[-1] <= 3.0 + 0.25 + 2 / 30


def test_a_rising_rejected_count_stops_the_session(tmp_path):
    """A frame of the session's epoch, ahead in sequence, beyond the robot's limits: refused."""
    def beyond(emu, session):
        epoch = session.result.start.epoch
        _inject(emu, encode_command(Command(seq=1000, amp_right=0.75, amp_left=0.0, zeta=1.0, epoch=epoch)))

    _, result = _run_with(tmp_path, beyond)
    assert result.reason.startswith("robot refusing commands: its rejected count rose by 1 (0 -> 1)")
    assert 3.0 <= result.t[-1] <= 3.0 + 0.25 + 2 / 30


def test_a_robot_that_obeys_nothing_stops_the_session_one_t_s_after_a_command(tmp_path):
    """From 3 s on the robot still reports but takes no frame (its receiver hears nothing): the
    first command after that is not taken, and one t_s later the session stops."""

    def deafen(emu, _):
        emu.firmware.feed = lambda data: []

    session, result = _run_with(tmp_path, deafen)
    t_s = session.config.sample_time
    m = re.match(r"robot not obeying: frame (\d+) sent at t = ([\d.]+) s not taken within t_s = 1 s "
                 r"\(its last status, t = [\d.]+ s: last_seq (\d+)", result.reason)  # fmt: skip
    assert m, result.reason
    seq, sent, last_seq = int(m.group(1)), float(m.group(2)), int(m.group(3))
    assert 3.0 <= sent <= 4.0 + 1e-9 and last_seq == seq - 1
    assert result.t[-1] == pytest.approx(sent + t_s, abs=1.5 / 30)


# --- the authenticated mode ------------------------------------------------------------------------
def test_an_authenticated_session_runs_and_every_frame_carries_a_mac(tmp_path):
    session = _session(tmp_path, key=KEY)
    result = session.run(3.0)
    assert result.reason == "completed" and result.authenticated
    assert session.emulator.authenticated and result.start.status.authenticated
    assert all(st.authenticated for _, st in result.statuses)
    fw_status = session.emulator.firmware.status()
    assert fw_status["authenticated"] and fw_status["auth_failures"] == 0 and fw_status["accepted"] >= 3
    assert read_session(result.log_dir)[0]["link"]["authenticated"] is True


@pytest.mark.parametrize(("host", "robot", "reason"), [
    (KEY, None, "robot unauthenticated: "),
    (KEY, OTHER_KEY, "robot authentication failed: "),
    (None, KEY, "robot authenticated, this host is not: "),
])  # fmt: skip
def test_a_robot_of_the_other_mode_or_key_is_refused(tmp_path, host, robot, reason):
    session = _session(tmp_path, key=host, emulator_options={"key": robot})
    result = session.run(3.0)
    assert result.reason.startswith(reason), result.reason
    assert result.sent == 0 and not [e for e in session.emulator.servo_log if e.reason == "command"]


def test_forged_and_cut_macs_are_refused_and_counted_and_the_session_goes_on(tmp_path):
    """Frames from a transmitter without the key, 3 s in: a forged MAC (valid CRC), a frame
    signed with another key, a plain frame, a MAC cut short: none is obeyed, the robot counts
    them, and the session (whose own frames are still taken) completes."""
    def attack(emu, session):
        epoch = (session.result.start.epoch + 5) & 0xFFFFFFFF  # ahead: would start a session
        cmd = Command(seq=3, amp_right=0.6, amp_left=0.6, zeta=3.0, epoch=epoch)
        signed = cobs_decode(encode_command(cmd, key=KEY)[1:-1])
        body = signed[: -2 - MAC_LEN]

        def sealed(raw):
            return b"\x00" + cobs_encode(raw + crc16_ccitt_false(raw).to_bytes(2, "big")) + b"\x00"

        _inject(emu, sealed(body + bytes(MAC_LEN)) + encode_command(cmd, key=OTHER_KEY) + encode_command(cmd)
                + sealed(body + signed[-2 - MAC_LEN : -6]))  # fmt: skip

    session, result = _run_with(tmp_path, attack, key=KEY, duration=5.0)
    assert result.reason == "completed"
    st = session.emulator.firmware.status()
    assert (st["bad_mac"], st["missing_mac"], st["malformed"]) == (2, 1, 1) and st["auth_failures"] == 3
    assert st["epoch"] == result.start.epoch  # no session was taken over
    assert result.statuses[-1][1].auth_failures == 3  # and the host sees the count
    assert not [e for e in session.emulator.servo_log if e.reason == "command" and e.pair.right.gammaA > 0.59]


def test_a_replayed_authenticated_frame_is_stale_and_stops_the_session(tmp_path):
    """The session's own handshake frame recorded and sent again (a valid MAC): the sequence
    number says it is old, the robot counts it stale, the session stops."""
    def replay(emu, session):
        _inject(emu, encode_command(stop_command(0, session.result.start.epoch), key=KEY))

    _, result = _run_with(tmp_path, replay, key=KEY)
    assert result.reason.startswith("stale frames: the robot's stale count rose by 1")


def test_an_authenticated_robot_takes_only_later_epochs_so_an_old_session_cannot_be_replayed():
    """Frames recorded from an earlier session (its epoch behind the robot's current one) are
    stale, however many sessions ago; the handshake takes an epoch ahead of the robot's."""
    clock = SimClock()
    with RobotEmulator(clock=clock, key=KEY) as emu:
        recorded = []
        for _ in range(6):  # six sessions, one after the other, each recorded by an eavesdropper
            with RobotLink(emu.port, key=KEY) as link:
                start = link.handshake(wait=lambda s: (clock.advance(0.05), emu.poll(timeout=s)))
                recorded.append(encode_command(link.send_fins(0.3, 0.3, 2.0), key=KEY))
                emu.poll(timeout=0.05)
                assert emu.firmware.status()["epoch"] == start.epoch
            emu.poll(timeout=0.05)
        epochs = [int.from_bytes(cobs_decode(r[1:-1])[2:6], "big") for r in recorded]
        assert all(b > a for a, b in itertools.pairwise(epochs))  # each ahead of the last
        stale = emu.firmware.status()["stale"]
        for frame in recorded:  # replayed, oldest first
            _inject(emu, frame)
        emu.poll(timeout=0.05)
        st = emu.firmware.status()
        assert st["stale"] == stale + 6 and st["epoch"] == epochs[-1]
        assert emu.servo_log[-1].reason == "stop"  # the last session's close: nothing replayed ran


def test_a_keyless_robot_link_reads_no_authenticated_status_and_vice_versa():
    status = Status(epoch=5, seq=4, last_seq=3, fin_state=1, watchdog=1, flags=1, watchdog_left=1.0,
                    supply_voltage=None, uptime=1.0, accepted=3, bad_frames=0, rejected=0, stale=0, lost=0,
                    auth_failures=1, fingerprint=0x12345678)  # fmt: skip
    limits = RobotLimits.from_robot(RobotParams.paper())
    signed = encode_status(status, KEY) + encode_limits(limits, 5, 4, KEY)
    plain = encode_status(status)
    keyed, keyless = FrameDecoder(key=KEY), FrameDecoder()
    assert keyed.feed_frames(signed)[0] == Status(**{**status.__dict__, "authenticated": True})
    assert keyed.last_limits.authenticated and keyed.stats.limits == 1
    assert keyless.feed_frames(signed) == [] and keyless.stats.unkeyed_mac == 2
    assert keyed.feed_frames(plain) == [] and keyed.stats.missing_mac == 1
    assert len(signed) == 50 + 49 and len(plain) == 42
    raw = cobs_decode(signed[1:49])
    assert raw[1] == 0xC1 and raw[-10:-2] == frame_mac(KEY, raw[:-10])


# --- the monitor alone -------------------------------------------------------------------------------
def _status(**kw):
    base = dict(epoch=9, seq=0, last_seq=0, fin_state=2, watchdog=0, flags=1, watchdog_left=0.0,
                supply_voltage=None, uptime=1.0, accepted=1, bad_frames=0, rejected=4, stale=65535,
                lost=0)  # fmt: skip
    return Status(**{**base, **kw})


def test_status_monitor_counts_rises_modulo_2_16_and_dates_frames():
    start = SessionStart(_status(), None, 9)
    mon = StatusMonitor(start, obey_within=1.0)
    assert mon.check(_status(seq=1), 0.25) is None  # nothing rose
    assert "stale count rose by 2 (65535 -> 1)" in mon.check(_status(stale=1), 0.5)  # wrapped
    mon = StatusMonitor(start, obey_within=1.0)
    mon.sent(1, 2.0)
    assert mon.overdue(2.99) is None and mon.overdue(3.0) is None  # no status since: silence decides
    assert mon.check(_status(last_seq=0, seq=2), 2.5) is None
    assert mon.overdue(3.0).startswith("robot not obeying: frame 1 sent at t = 2.00 s")
    assert mon.check(_status(last_seq=1, seq=3), 3.1) is None and mon.overdue(5.0) is None  # taken
    assert mon.check(_status(epoch=0, flags=0), 4.0).startswith(
        "foreign epoch: the robot's status at t = 4.00 s follows no session (the robot restarted)")
    with pytest.raises(ValueError, match="obey_within"):
        StatusMonitor(start, obey_within=0.0)


# --- link keys ---------------------------------------------------------------------------------------
def test_key_files_are_read_strictly_and_only_from_outside_the_repository(tmp_path, monkeypatch):
    from fishlab.config import CHECKOUT

    path = new_key_file(tmp_path / "keys" / "robot.key")
    assert oct(path.stat().st_mode & 0o777) == "0o600" and len(load_key(path)) == 32
    with pytest.raises(ParameterError, match="exists; a link key is not overwritten"):
        new_key_file(path)
    path.chmod(0o644)
    with pytest.raises(ParameterError, match=r"readable by others .*chmod 600"):
        load_key(path)
    path.chmod(0o600)
    bad = tmp_path / "bad.key"
    for text in ("abc\n", "zz" * 32, "00" * 31, "00" * 33):
        bad.write_text(text)
        bad.chmod(0o600)
        with pytest.raises(ParameterError, match="not a link key file"):
            load_key(bad)
    with pytest.raises(ParameterError, match="not found"):
        load_key(tmp_path / "none.key")
    if CHECKOUT is not None:
        with pytest.raises(ParameterError, match="inside the repository"):
            load_key(CHECKOUT / "data" / "live.toml")
        with pytest.raises(ParameterError, match="never written inside the repository"):
            new_key_file(CHECKOUT / "robot.key")
        with pytest.raises(ParameterError, match="never written inside the repository"):
            fw.key_header(path, CHECKOUT / "firmware" / "port" / "robot_key.h")
    header = fw.key_header(path, tmp_path / "inc" / "robot_key.h")
    assert "FISH_LINK_KEY_INIT { 0x" in header.read_text() and oct(header.stat().st_mode & 0o777) == "0o600"
    # the environment variable wins over data/live.toml; "none" means no key
    monkeypatch.delenv("FISHLAB_LINK_KEY_FILE", raising=False)
    assert configured_key_file("") is None and configured_key_file("none") is None
    assert configured_key_file(str(path)) == path
    monkeypatch.setenv("FISHLAB_LINK_KEY_FILE", str(path))
    assert configured_key_file("/elsewhere.key") == path
    config = LiveConfig.default()
    assert config.key_file == "" and config.link_key() == (load_key(path), path)
    monkeypatch.setenv("FISHLAB_LINK_KEY_FILE", "none")
    assert config.link_key() == (None, None)


def test_the_configured_key_reaches_the_session_and_its_emulator(tmp_path, monkeypatch):
    path = new_key_file(tmp_path / "robot.key")
    toml = tmp_path / "live.toml"
    text = Path(LiveConfig.default().source).read_text()
    toml.write_text(text.replace('key_file = ""', 'key_file = "robot.key"'))  # relative
    monkeypatch.delenv("FISHLAB_LINK_KEY_FILE", raising=False)
    config = LiveConfig.from_toml(toml)
    assert config.key_file == str(tmp_path / "robot.key")
    session = Session("pid", config=config, log_root=tmp_path / "logs")
    assert session.key == load_key(path) and session.key_file == path
    result = session.run(2.0)
    assert result.reason == "completed" and result.authenticated and session.emulator.authenticated
    with pytest.raises(ValueError, match="key must be 32 bytes"):
        Session("pid", key=b"short")
    with pytest.raises(ParameterError, match="not found"):
        Session("pid", key=tmp_path / "missing.key")
