"""The identification protocol as a controller: its schedule, and a live (emulated) session whose
log the identification segments into the protocol's experiments."""

import dataclasses
import math

import numpy as np
import pytest

from fishlab.control.protocol import IdentificationProtocol
from fishlab.identification.design import IdentificationDesign
from fishlab.identification.identify import identify_session
from fishlab.identification.segments import segment_session
from fishlab.params import ParameterError
from fishlab.sessionlog import read_session

DESIGN = dataclasses.replace(IdentificationDesign.default(), settle_beats=3, average_beats=3, coast_beats=3,
                             bootstrap=5)  # fmt: skip
GRID = [("right", math.radians(40), 3.5), ("left", math.radians(40), 1 / 3.5)]


def test_schedule(robot):
    p = IdentificationProtocol(robot, DESIGN, GRID)
    assert len(p.schedule) == 2 * (3 + 3 + 3) and p.duration == 18.0
    first = [p.step(float(k), np.zeros(6), None) for k in range(9)]
    assert all(c.gamma_AR == math.radians(40) and c.gamma_AL == 0 and c.zeta == 3.5 for c in first[:6])
    assert all(c.gamma_AR == c.gamma_AL == 0 for c in first[6:])
    assert p.step(9.0, np.zeros(6), None).gamma_AL == math.radians(40)
    for k in range(10, 20):
        p.step(float(k), np.zeros(6), None)
    assert p.finished and p.step(20.0, np.zeros(6), None).gamma_AR == 0
    p.reset()
    assert not p.finished
    full = IdentificationProtocol(robot)
    d = IdentificationDesign.default()
    n = 2 * d.amplitude_count * d.zeta_count * d.repeats
    assert len(full.schedule) == n * (d.settle_beats + d.average_beats + d.coast_beats)
    with pytest.raises(ParameterError):
        IdentificationProtocol(robot, DESIGN, [("right", math.radians(50), 3.5)])
    with pytest.raises(ValueError, match="period"):
        IdentificationProtocol(robot, DESIGN, GRID, sample_time=0.5)


def test_a_live_session_records_an_identifiable_log(robot, tmp_path):
    from fishlab.hardware.live import Session

    protocol = IdentificationProtocol(robot, DESIGN, GRID)
    result = Session(protocol, robot=robot, log_root=tmp_path).run(protocol.duration + 2.0)
    assert result.reason == "completed" and protocol.finished
    header, data = read_session(result.log_dir)
    segments = segment_session(data, robot, DESIGN)
    assert [s.side for s in segments] == ["right", "left"]
    assert [s.zeta for s in segments] == pytest.approx([z for _, _, z in GRID], rel=1e-9)  # 10 digits
    for s in segments:
        assert s.beats == DESIGN.settle_beats + DESIGN.average_beats
        assert s.turning.stop - s.turning.start == pytest.approx((DESIGN.average_beats - 1) * 30, abs=1)
        assert s.coast_all.stop - s.coast_all.start >= 2 * 30
    res, header = identify_session(result.log_dir, robot, DESIGN)
    assert "true_parameters" not in header  # a live log carries no true values
    assert all(math.isfinite(v) and v > 0 for v in res.estimate.values())
