"""fishlab.sweep: specs, rows equal to direct trials, the same bits on any scheduler, the cache."""

import dataclasses
import json
import math

import pytest
from distributed import LocalCluster
from fishlab.sweep import TIMING_KEYS, SweepCache, TrialSpec, grid, load_sweep, run_sweep

from fishlab.cli import main
from fishlab.control import PIDGains
from fishlab.experiment import sweep as sweep_module
from fishlab.experiment.simulation import run_trial
from fishlab.params import ParameterError, RobotParams
from fishlab.reference import circle_reference
from fishlab.settings import LoopOptions

DURATION = 20.0  # s: short trials (the tests check plumbing and determinism, not tracking)


@pytest.fixture(scope="module")
def cluster():
    """A real two-worker cluster for the whole module (its address); its dashboard on any free port,
    so that another cluster on this machine (dask's default port 8787) does not fail the tests."""
    with LocalCluster(n_workers=2, threads_per_worker=1, host="127.0.0.1", dashboard_address=":0") as c:
        yield c.scheduler_address


def _same(a: dict, b: dict, timing: bool = False) -> bool:
    """Equal bit for bit (NaN equal to NaN), leaving out the wall-clock keys unless ``timing``."""
    keys = set(a) | set(b)
    if not timing:
        keys -= set(TIMING_KEYS)
    for k in keys:
        x, y = a.get(k, "<missing>"), b.get(k, "<missing>")
        if isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y):
            continue
        if x != y:
            return False
    return True


def _specs():
    return [
        TrialSpec("pid", 0, duration=DURATION),
        TrialSpec("backstepping", 1, duration=DURATION, robot={"body.added_inertia": -2.0e-3},
                  scaling="unit"),
        TrialSpec("pid", 2, duration=DURATION, plant_robot={"body.drag_coef": 0.46}, gains={"KP2": 2.0}),
        TrialSpec("backstepping", 0, duration=DURATION, reference="circle", loop={"measurement": "exact"}),
        TrialSpec("pid", 3, duration=DURATION, loop={"base": "paper_literal", "latency_s": 0.2,
                                                      "walls": True}),
    ]


# --- the spec ------------------------------------------------------------------------------------
def test_spec_is_frozen_hashable_and_serialisable():
    loop = {"solver": "fast"}
    a = TrialSpec("pid", 3, duration=30, robot={"fin.span": 0.06, "body.mass": 0.8}, loop=loop)
    b = TrialSpec("pid", 3, duration=30.0, robot={"body.mass": 0.8, "fin.span": 0.06}, loop=loop)
    assert a == b and hash(a) == hash(b) and len({a, b}) == 1  # dict order does not matter
    assert a.robot == (("body.mass", 0.8), ("fin.span", 0.06)) and a.duration == 30.0
    with pytest.raises(AttributeError):
        a.seed = 4
    assert TrialSpec.from_dict(a.to_dict()) == a
    assert TrialSpec.from_json(a.to_json()) == a and json.loads(a.to_json())["robot"] == {"body.mass": 0.8,
                                                                                           "fin.span": 0.06}
    assert TrialSpec.from_toml(a.to_toml()) == a
    assert TrialSpec("pid", 0, scaling=None) == TrialSpec("pid", 0, scaling="unit")
    assert TrialSpec("pid", 0, scaling="default") == TrialSpec("pid", 0)  # "identified"
    assert a.hash() != TrialSpec("pid", 4, duration=30, robot=dict(a.robot), loop=dict(a.loop)).hash()


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"controller": "lqr"}, "controller must be one of"),
        ({"seed": -1}, "seed must be a non-negative integer"),
        ({"seed": 1.5}, "seed must be a non-negative integer"),
        ({"duration": 0.0}, "duration must be a finite number > 0"),
        ({"reference": "spiral"}, "reference must be one of"),
        ({"plant": "cfd"}, "plant must be one of"),
        ({"gamma0_deg": 190.0}, r"gamma0_deg must be in \(0, 180\)"),
        ({"robot": {"body.mass": "heavy"}}, r"robot\['body.mass'\] = 'heavy' must be a number"),
        ({"loop": {"wall": True}}, "loop: unknown option 'wall'"),
        ({"loop": {"seed": 3}}, "loop: unknown option 'seed'"),  # the spec's own field
    ],
)
def test_spec_rejects_bad_fields(kwargs, message):
    fields = {"controller": "pid", "seed": 0} | kwargs
    with pytest.raises(ValueError, match=message):
        TrialSpec(**fields)
    with pytest.raises(ValueError, match="unknown field"):
        TrialSpec.from_dict({"controller": "pid", "seed": 0, "sead": 1})


def test_rows_equal_direct_run_trial_calls_bitwise():
    specs = _specs()
    rows = run_sweep(specs, scheduler="serial", cache=False, progress=False)
    paper = RobotParams.paper()
    direct = [
        run_trial("pid", seed=0, duration=DURATION),
        run_trial("backstepping", seed=1, duration=DURATION, scaling="unit",
                  robot=paper.with_values(added_inertia=-2.0e-3)),
        run_trial("pid", seed=2, duration=DURATION, plant_robot=paper.with_values(drag_coef=0.46),
                  gains=dataclasses.replace(PIDGains.paper(), KP2=2.0)),
        run_trial("backstepping", seed=0, duration=DURATION, reference=circle_reference(),
                  measurement="exact"),
        run_trial("pid", seed=3, duration=DURATION,
                  loop=LoopOptions.paper_literal().with_values(latency_s=0.2, walls=True)),
    ]  # fmt: skip
    assert rows.executed == 5 and rows.cached == 0
    for spec, row, trial in zip(specs, rows, direct, strict=True):
        assert row["error"] is None
        metrics = trial.metrics()
        for key, value in metrics.items():
            if key not in TIMING_KEYS:
                assert row[key] == value or (math.isnan(row[key]) and math.isnan(value)), key  # bit for bit
        assert {k: row[k] for k in spec.to_dict()} == spec.to_dict()
        assert set(metrics) <= set(row) and {"fins_at_bound_fraction", "wall_contact_s"} <= set(row)
    assert rows[2]["gains"] == {"KP2": 2.0} and rows[0]["robot"] == {}
    assert rows[4]["loop"] == {"base": "paper_literal", "latency_s": 0.2, "walls": True}


# --- schedulers and the cache --------------------------------------------------------------------
def test_cluster_equals_serial_and_the_cache_resumes(cluster, tmp_path):
    specs = _specs()
    serial = run_sweep(specs, scheduler="serial", cache=False, progress=False)
    folder = tmp_path / "cache"
    first = run_sweep(specs, scheduler=cluster, cache=folder, progress=False)
    assert first.executed == 5
    assert all(_same(a, b) for a, b in zip(serial, first, strict=True))  # bitwise, whatever the scheduler
    lines = (folder / "trials.jsonl").read_text().splitlines()
    assert len(lines) == 5
    # a second run does no work: every row from the cache, identical (timings included)
    again = run_sweep(specs, scheduler=cluster, cache=folder, progress=False)
    assert again.executed == 0 and again.cached == 5
    assert all(_same(a, b, timing=True) for a, b in zip(first, again, strict=True))
    # an interrupted sweep: two finished trials and a line torn mid-write; the resumed run does the rest
    (folder / "trials.jsonl").write_text("\n".join(lines[:2]) + "\n" + lines[2][:40])
    resumed = run_sweep(specs, scheduler=cluster, cache=folder, progress=False)
    assert resumed.executed == 3 and resumed.cached == 2
    assert all(_same(a, b) for a, b in zip(serial, resumed, strict=True))
    stored = [json.loads(line) for line in (folder / "trials.jsonl").read_text().splitlines()]
    assert len(stored) == 5 and {e["key"] for e in stored} == {r["key"] for r in serial}


def test_a_failing_trial_is_recorded_and_the_others_complete(cluster, tmp_path):
    specs = [
        TrialSpec("pid", 0, duration=DURATION),
        TrialSpec("backstepping", 0, duration=DURATION, gamma0_deg=60.0),  # identified K at 45 deg only
        TrialSpec("pid", 1, duration=DURATION, robot={"body.added_inertia": 1.0e-3}),  # J3 <= 0
        TrialSpec("pid", 0, duration=DURATION),  # a duplicate runs once
    ]
    rows = run_sweep(specs, scheduler=cluster, cache=tmp_path, progress=False)
    assert rows.executed == 3
    assert rows[0]["error"] is None and _same(rows[0], rows[3], timing=True)
    assert rows[1]["error"].startswith("ValueError: IdentifiedScaling") and "60 deg" in rows[1]["error"]
    assert rows[2]["error"].startswith("ParameterError:") and "added_inertia" in rows[2]["error"]
    assert all(math.isnan(rows[i]["position_error_m"]) for i in (1, 2))
    assert run_sweep(specs, scheduler=cluster, cache=tmp_path, progress=False).executed == 0  # errors cached
    retried = run_sweep(specs, scheduler=cluster, cache=tmp_path, progress=False, retry_errors=True)
    assert retried.executed == 2 and retried[1]["error"] == rows[1]["error"]


def test_local_default_cluster(tmp_path):
    specs = [TrialSpec("pid", seed, duration=5.0) for seed in (0, 1)]
    rows = run_sweep(specs, cache=tmp_path, progress=False)  # scheduler=None: a local cluster
    serial = run_sweep(specs, scheduler="serial", cache=False, progress=False)
    assert rows.executed == 2 and all(_same(a, b) for a, b in zip(rows, serial, strict=True))
    assert run_sweep(specs, cache=tmp_path, progress=False).executed == 0  # no cluster needed now


def _worker_settings():
    import dask

    return {key: dask.config.get(key) for key in sweep_module.LOCAL_CLUSTER_CONFIG}


def test_local_cluster_quiets_its_workers_and_leaves_the_config_alone():
    from distributed import Client

    before = _worker_settings()  # here, in this process
    with sweep_module.local_cluster(1, host="127.0.0.1", dashboard_address=":0") as cl, Client(cl) as client:
        (settings,) = client.run(_worker_settings).values()
        assert settings == sweep_module.LOCAL_CLUSTER_CONFIG
    assert _worker_settings() == before


def test_default_cache_folder_and_name(monkeypatch, tmp_path):
    monkeypatch.setenv("FISHLAB_RESULTS", str(tmp_path))
    specs = [TrialSpec("pid", 0, duration=2.0)]
    rows = run_sweep(specs, scheduler="serial", progress=False)
    assert rows.name.startswith("sweep-") and rows.cache_dir == tmp_path / "sweeps" / rows.name
    assert (rows.cache_dir / "trials.jsonl").is_file()
    named = run_sweep(specs, scheduler="serial", progress=False, name="mine")
    assert named.cache_dir == tmp_path / "sweeps" / "mine" and named.executed == 1


def test_the_cache_has_one_writer_and_workers_must_run_the_same_code(tmp_path):
    with SweepCache(tmp_path), pytest.raises(RuntimeError, match="another sweep is writing"):
        SweepCache(tmp_path)
    spec = TrialSpec("pid", 0, duration=2.0)
    out = sweep_module._task({"spec": spec.to_dict(), "key": "k", "code": "0" * 64})
    assert not out["cacheable"] and "other fishlab code" in out["row"]["error"]
    code = sweep_module.code_hash()
    assert len(code) == 64 and code == sweep_module.code_hash()


# --- grids, files and the command ---------------------------------------------------------------
def test_grid_order_and_axes():
    axes = {"robot.body.drag_coef": [0.3, 0.4], "gamma0_deg": [45, 60]}
    fixed = {"duration": 10.0, "scaling": "unit", "robot": {"fin.span": 0.06}}
    specs = grid(["backstepping", "pid"], [0, 1], axes, **fixed)
    assert len(specs) == 16 and len(set(specs)) == 16
    order = [(s.controller, s.seed) for s in specs[:4]]
    assert order == [("backstepping", 0), ("pid", 0), ("backstepping", 1), ("pid", 1)]
    assert specs[0].robot == (("body.drag_coef", 0.3), ("fin.span", 0.06)) and specs[0].gamma0_deg == 45.0
    assert specs[-1].robot == (("body.drag_coef", 0.4), ("fin.span", 0.06)) and specs[-1].gamma0_deg == 60.0
    with pytest.raises(ValueError, match="unknown axis 'drag'"):
        grid(["pid"], [0], {"drag": [1.0]})
    with pytest.raises(ValueError, match="also set as a fixed value"):
        grid(["pid"], [0], {"robot.fin.span": [0.05]}, robot={"fin.span": 0.06})


def test_example_spec_file_loads():
    from fishlab.config import DATA_DIR

    name, specs = load_sweep(DATA_DIR / "sweeps" / "example.toml")
    assert name == "example" and len(specs) == 16 and {s.scaling for s in specs} == {"unit"}


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[sweep]\ncontrollers = ['pid']\nseeds = [0]\n[grid]\n", r"unknown section \[grid\]"),
        ("[sweep]\ncontrollers = ['pid']\nseeds = [0]\nduraton = 3.0\n", r"\[sweep\] unknown key 'duraton'"),
        ("[sweep]\ncontrollers = ['pid']\n", r"\[sweep\] missing key 'seeds'"),
        ("[sweep]\ncontrollers = 'pid'\nseeds = [0]\n", r"\[sweep\] controllers = 'pid' has type str"),
        ("[sweep]\ncontrollers = ['pid']\nseeds = [0]\n[axes]\nspeed = [1.0]\n", "unknown axis 'speed'"),
        ("[sweep]\ncontrollers = ['pid']\nseeds = [0]\n[axes]\ngamma0_deg = 30.0\n",
         r"\[axes\] gamma0_deg = 30.0 must be a list"),
        ("[sweep]\ncontrollers = ['pid']\nseeds = [0]\n[axes]\n'robot.body.masss' = [1.0]\n",
         r"\[body\] has no key 'masss'"),
        ("[sweep]\ncontrollers = ['pid']\nseeds = [0]\n[axes]\n'robot.body.added_inertia' = [1e-3]\n",
         "added_inertia = 0.001 must be < body inertia"),
        ("[sweep]\ncontrollers = ['pid']\nseeds = [0]\ngains = {KP9 = 1.0}\n", "gains override 'KP9'"),
        ("[sweep]\ncontrollers = ['pid']\nseeds = [0]\nloop = {feedback = 'oracle'}\n",
         "feedback = 'oracle'"),
        ("[sweep]\ncontrollers = ['pid']\nseeds = [0]\nloop = {base = 'ideal'}\n", "base = 'ideal'"),
    ],
)
def test_sweep_file_is_validated_strictly(tmp_path, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ParameterError, match=message) as info:
        load_sweep(path)
    assert str(path) in str(info.value)


def test_cli_sweep(cluster, tmp_path, capsys):
    spec = tmp_path / "tiny.toml"
    spec.write_text('[sweep]\nname = "tiny"\ncontrollers = ["backstepping", "pid"]\nseeds = [0]\n'
                    'duration = 5.0\nscaling = "unit"\n[axes]\n"robot.body.drag_coef" = [0.35, 0.45]\n')
    out = tmp_path / "out"
    assert main(["sweep", str(spec), "--scheduler", cluster, "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "body.drag_coef=0.35" in text and "body.drag_coef=0.45" in text and "fins at bound" in text
    assert "4 trials (4 run now, 0 from the cache, 0 failed)" in text
    assert len((out / "trials.jsonl").read_text().splitlines()) == 4
    assert main(["sweep", str(spec), "--scheduler", cluster, "--out", str(out)]) == 0
    assert "(0 run now, 4 from the cache" in capsys.readouterr().out
    spec.write_text("[sweep]\ncontrollers = ['pid']\nseeds = [0]\nrobots = 1\n")
    assert main(["sweep", str(spec), "--scheduler", "serial", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "fishlab sweep: error:" in err and str(spec) in err and "'robots'" in err


def test_cli_help_shows_an_example(capsys):
    with pytest.raises(SystemExit):
        main(["sweep", "--help"])
    text = capsys.readouterr().out
    assert "[axes]" in text and "--scheduler tcp://host:8786" in text


def _dies_once(payload):
    """A task that kills its worker process the first time it runs (a marker file remembers)."""
    import os
    from pathlib import Path

    marker = Path(payload["marker"])
    if not marker.exists():
        marker.write_text("died")
        os._exit(1)
    return {"row": {"key": payload["key"], "value": 42}, "cacheable": True}


def test_a_task_whose_worker_dies_runs_again_elsewhere(cluster, tmp_path):
    import sys

    import cloudpickle

    # the workers cannot import this test module: send _dies_once by value
    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    try:
        got = []
        payloads = [{"key": "k0", "marker": str(tmp_path / "died")}]
        sweep_module._run_distributed(payloads, cluster, 0, False, got.append, task=_dies_once)
    finally:
        cloudpickle.unregister_pickle_by_value(sys.modules[__name__])
    assert (tmp_path / "died").read_text() == "died"  # the first worker died in the task
    assert got == [{"row": {"key": "k0", "value": 42}, "cacheable": True}]  # and it ran again


# --- the spec file goes through the hardened reader ------------------------------------------------
_BAD_SPECS = {
    "not UTF-8": (b"\xff\xfe[sweep]\x80 garbage", "not UTF-8 text"),
    "5000-deep array": (b"[sweep]\ncontrollers = ['pid']\nseeds = " + b"[" * 5000 + b"0" + b"]" * 5000,
                        "nested too deeply"),
    "400-digit duration": (b"[sweep]\ncontrollers = ['pid']\nseeds = [0]\nduration = " + b"7" * 400 + b"\n",
                           r"\[sweep\] duration is an integer of \d+ bits, too large"),
    "3 MB spec": (b"[sweep]\ncontrollers = ['pid']\nseeds = [0]\n" + b"# padding\n" * 300_000,
                  r"larger than 1048576 bytes \(1 MiB\)"),
}  # fmt: skip


@pytest.mark.parametrize("case", [*_BAD_SPECS, "a folder"])
def test_bad_spec_files_are_one_parameter_error_naming_the_file(tmp_path, case):
    path = tmp_path / "spec.toml"
    if case == "a folder":
        path.mkdir()
        message = "is a folder"
    else:
        data, message = _BAD_SPECS[case]
        path.write_bytes(data)
    with pytest.raises(ParameterError, match=message) as info:
        load_sweep(path)
    assert str(info.value).startswith(f"{path}: ")


@pytest.mark.parametrize("case", [*_BAD_SPECS, "a folder"])
def test_cli_sweep_bad_spec_files_exit_2_without_a_traceback(tmp_path, case):
    import subprocess
    import sys

    path = tmp_path / "spec.toml"
    if case == "a folder":
        path.mkdir()
    else:
        path.write_bytes(_BAD_SPECS[case][0])
    proc = subprocess.run([sys.executable, "-m", "fishlab.cli", "sweep", str(path), "--scheduler", "serial",
                           "--out", str(tmp_path / "out")], capture_output=True, text=True, timeout=300,
                          check=False)  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    # stdout holds at most the line naming the chosen robot and scaling, said before the spec is read
    assert "Traceback" not in proc.stderr and all(ln.startswith("robot ") for ln in proc.stdout.splitlines())
    (line,) = proc.stderr.strip().splitlines()
    assert line.startswith(f"fishlab sweep: error: {path}: ")


def test_damaged_cache_lines_are_counted_and_their_trials_run_again(tmp_path, capsys):
    specs = [TrialSpec("pid", seed, duration=3.0) for seed in range(3)]
    folder = tmp_path / "cache"
    first = run_sweep(specs, scheduler="serial", cache=folder, progress=False)
    assert (first.executed, first.damaged_lines, first.rerun_damaged) == (3, 0, 0)
    path = folder / "trials.jsonl"
    lines = path.read_bytes().splitlines(keepends=True)
    # line 2 damaged in its row (key legible), a garbage line (no key), line 3 torn mid-write
    damaged = lines[1][:60] + b"\xff\x00" + lines[1][62:]
    path.write_bytes(lines[0] + damaged + b"\x01garbage\n" + lines[2][:50])
    copy = tmp_path / "copy"
    copy.mkdir()
    (copy / "trials.jsonl").write_bytes(path.read_bytes())
    with SweepCache(copy) as cache:  # (opening cuts the torn last line off)
        assert cache.skipped == 3 and cache.damaged_keys == {first[1]["key"], first[2]["key"]}
    again = run_sweep(specs, scheduler="serial", cache=folder, progress=False)
    assert (again.executed, again.cached, again.damaged_lines, again.rerun_damaged) == (2, 1, 3, 2)
    assert all(_same(a, b) for a, b in zip(first, again, strict=True))
    # the CLI says so
    spec = tmp_path / "tiny.toml"
    spec.write_text('[sweep]\nname = "tiny"\ncontrollers = ["pid"]\nseeds = [0, 1]\nduration = 3.0\n')
    out = tmp_path / "out"
    assert main(["sweep", str(spec), "--scheduler", "serial", "--out", str(out)]) == 0
    assert "cache: " not in capsys.readouterr().out
    text = (out / "trials.jsonl").read_bytes()
    (out / "trials.jsonl").write_bytes(text[: len(text) - 30])  # the last line torn
    assert main(["sweep", str(spec), "--scheduler", "serial", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "(1 run now, 1 from the cache, 0 failed)" in printed
    assert f"cache: 1 damaged line of {out}/trials.jsonl skipped; 1 trial of this sweep run again" in printed


def test_read_toml_refuses_nesting_beyond_its_bound_that_tomllib_parses(tmp_path):
    from fishlab.config import MAX_NESTING, read_toml

    path = tmp_path / "deep.toml"
    for depth, ok in ((MAX_NESTING - 1, True), (MAX_NESTING + 5, False)):  # [sweep] adds one level
        path.write_text("[sweep]\nseeds = " + "[" * depth + "0" + "]" * depth + "\n")
        if ok:
            assert read_toml(path)["sweep"]["seeds"]
        else:
            with pytest.raises(ParameterError, match=f"nested deeper than {MAX_NESTING} levels"):
                read_toml(path)
