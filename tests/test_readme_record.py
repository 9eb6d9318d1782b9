"""The README's results and figures come from the computation (fishlab.publish).

The first four tests compare the checkout with its record, docs/results/manifest.json, without
running anything: they are the same on a fresh clone, in seconds. When one fails, run
`fishlab reproduce` (full mode, Table I's robot) and commit README.md, docs/figures/ and the record.
The others test the machinery on a scratch checkout.
"""

import json
import re
from pathlib import Path

import pytest

from fishlab import publish as pub
from fishlab.config import fingerprint, input_files
from fishlab.viz import tables

ROOT = Path(__file__).resolve().parents[1]


def _fail_with(problems):
    assert not problems, "\n".join(problems) + f"\n-> {pub.REGENERATE}"


def test_readme_blocks_are_the_recorded_ones():
    _fail_with(pub.check_blocks(ROOT))


def test_committed_figures_are_the_recorded_ones():
    _fail_with(pub.check_figures(ROOT))


def test_the_record_is_of_this_code_and_data():
    _fail_with(pub.check_inputs(ROOT))


def test_the_record_comes_from_a_full_run_on_table_i():
    _fail_with(pub.check_run(ROOT))


def _results_section(text: str) -> str:
    """The README's results section, its generated blocks included (a block's own headings, such as
    the claims table's, do not end the section)."""
    start = text.index("## What the reproduction found")
    masked = pub.BLOCK_PATTERN.sub(lambda m: "x" * len(m.group(0)), text)  # the same length, no "## "
    end = masked.index("\n## ", start + 3)
    return text[start:end]


def test_the_results_section_quotes_no_number_outside_its_generated_blocks():
    """Measured numbers stand only in the generated blocks; the prose around them cites equations,
    decisions and notebooks by number, and links to the notebooks for the rest."""
    prose = pub.BLOCK_PATTERN.sub("", _results_section((ROOT / "README.md").read_text()))
    prose = re.sub(r"\]\([^)]*\)|`[^`]*`|<!--.*?-->", "", prose)
    measured = re.compile(r"\d+\.\d+|\d+(?:,\d{3})*\s*(?:%|m|mm|cm|deg|rad|s|ms|kg|x)\b")
    found = [m.group(0) for m in measured.finditer(prose)]
    assert not found, f"numbers typed into the README's results prose (generate them in a notebook): {found}"
    assert len(pub.readme_blocks(_results_section((ROOT / "README.md").read_text()))) >= 5


def test_the_readme_shows_the_published_figures_and_make_publishes():
    shown = set(re.findall(r"\(docs/figures/([^)\s]+)\.png\)", (ROOT / "README.md").read_text()))
    assert shown == set(pub.README_FIGURES)
    makefile = (ROOT / "Makefile").read_text()
    assert re.search(r"^readme:\n\tfishlab readme$", makefile, flags=re.MULTILINE)
    assert re.search(r"^readme-figures: readme$", makefile, flags=re.MULTILINE)


# --- the machinery, on a scratch checkout ----------------------------------------------------------
README = """# x

## What the reproduction found

<!-- results: nb_a -->
old
<!-- /results -->

text ![f](docs/figures/fig01_robot_geometry.png)

<!-- results: nb_b -->
<!-- /results -->

## Next
"""


def _notebook(cells):
    return json.dumps({"cells": [{"cell_type": "code", "id": str(i), "metadata": {}, "outputs": [],
                                  "execution_count": None, "source": s} for i, s in enumerate(cells)],
                       "metadata": {}, "nbformat": 4, "nbformat_minor": 5})  # fmt: skip


@pytest.fixture
def checkout(tmp_path):
    root = tmp_path / "repo"
    for rel, text in {"fishlab/a.py": "x = 1\n", "data/robot.toml": "[a]\n", "data/README.md": "docs\n",
                      "data/sweeps/s.toml": "[s]\n", "data/sessions/2026/log.csv": "t\n",
                      "notebooks/01_a.ipynb": _notebook(["x = 1"]), "tests/test_a.py": "",
                      "benchmarks/b.py": "", "docs/design.md": "", "README.md": README}.items():  # fmt: skip
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return root


@pytest.fixture
def run(tmp_path, checkout, monkeypatch):
    """A finished full run for ``checkout``: two blocks and every README figure."""
    for name in ("FISHLAB_FAST", "FISHLAB_ROBOT", "FISHLAB_SCALING", "FISHLAB_CLAIMS_MAP"):
        monkeypatch.delenv(name, raising=False)
    results = tmp_path / "results"
    (results / "readme").mkdir(parents=True)
    (results / "figures").mkdir()
    (results / "readme" / "nb_a.md").write_text("| a |\n|---|\n| 1.5 m |\n")
    (results / "readme" / "nb_b.md").write_text("*b*\n")
    for name in pub.README_FIGURES:
        (results / "figures" / f"{name}.png").write_bytes(name.encode())
    pub.write_run_record(results, ["01_a.ipynb"], fingerprint(input_files("results", checkout)))
    return results


def test_the_fingerprint_leaves_out_what_cannot_change_results(checkout):
    names = [name for name, _ in input_files("results", checkout)]
    assert names == ["data/robot.toml", "data/sweeps/s.toml", "fishlab/a.py", "notebooks/01_a.ipynb"]
    before = fingerprint(input_files("results", checkout))
    for rel in ("tests/test_a.py", "benchmarks/b.py", "docs/design.md", "README.md", "data/README.md",
                "data/sessions/2026/log.csv"):  # fmt: skip
        (checkout / rel).write_text("changed\n")
    # a notebook counts by its cells' sources: outputs and metadata cannot change what it computes
    nb = json.loads((checkout / "notebooks/01_a.ipynb").read_text())
    nb["cells"][0]["outputs"] = [{"output_type": "stream", "name": "stdout", "text": "1\n"}]
    nb["metadata"]["kernelspec"] = {"name": "python3"}
    (checkout / "notebooks/01_a.ipynb").write_text(json.dumps(nb, indent=2))
    assert fingerprint(input_files("results", checkout)) == before
    for rel, text in (("fishlab/a.py", "x = 2\n"), ("data/sweeps/s.toml", "[t]\n"),
                      ("notebooks/01_a.ipynb", _notebook(["x = 2"]))):  # fmt: skip
        old = (checkout / rel).read_text()
        (checkout / rel).write_text(text)
        assert fingerprint(input_files("results", checkout)) != before, rel
        (checkout / rel).write_text(old)
    assert fingerprint(input_files("results", checkout)) == before


def test_the_sweep_cache_key_is_the_code_scope_fingerprint():
    from fishlab.experiment.sweep import code_hash

    assert code_hash() == fingerprint(input_files("code"))
    names = [name for name, _ in input_files("code")]
    assert all((n.startswith("fishlab/") and n.endswith(".py")) or re.fullmatch(r"data/[^/]+\.toml", n)
               for n in names)  # fmt: skip
    with pytest.raises(ValueError, match="scope"):
        input_files("everything")


def test_publish_fills_the_blocks_copies_the_figures_and_records_them(checkout, run):
    (checkout / "docs" / "figures").mkdir(parents=True)
    (checkout / "docs" / "figures" / "stale.png").write_bytes(b"old")
    written = pub.publish(run, checkout)
    readme = (checkout / "README.md").read_text()
    assert pub.readme_blocks(readme) == {"nb_a": "| a |\n|---|\n| 1.5 m |", "nb_b": "*b*"}
    assert readme.endswith("## Next\n") and "old" not in readme
    assert sorted(p.stem for p in (checkout / "docs" / "figures").glob("*.png")) == sorted(pub.README_FIGURES)
    assert (checkout / pub.MANIFEST) in written
    record = json.loads((checkout / pub.MANIFEST).read_text())
    assert record["fingerprint"] == fingerprint(input_files("results", checkout))
    assert set(record["inputs"]) == {n for n, _ in input_files("results", checkout)}
    assert record["settings"]["fast"] is False and "matplotlib" in record["versions"]
    assert pub.check_record(checkout) == []
    # publishing again changes nothing
    again = {p: p.read_bytes() for p in written}
    pub.publish(run, checkout)
    assert all(p.read_bytes() == b for p, b in again.items())


def test_the_record_names_what_no_longer_matches(checkout, run):
    pub.publish(run, checkout)
    readme = checkout / "README.md"
    readme.write_text(readme.read_text().replace("1.5 m", "1.4 m"))  # a number edited by hand
    assert pub.check_blocks(checkout) == ["README.md: the results block 'nb_a' is not the generated one"]
    (checkout / "docs" / "figures" / "fig01_robot_geometry.png").write_bytes(b"redrawn")
    (checkout / "docs" / "figures" / "fig02_dual_loop.png").unlink()
    assert pub.check_figures(checkout) == ["docs/figures/fig01_robot_geometry.png: not the recorded figure",
                                           "docs/figures/fig02_dual_loop.png: missing"]  # fmt: skip
    (checkout / "fishlab" / "a.py").write_text("x = 3\n")
    (checkout / "data" / "new.toml").write_text("[n]\n")
    (checkout / "notebooks" / "01_a.ipynb").unlink()
    [problem] = pub.check_inputs(checkout)
    assert ("changed: fishlab/a.py; added: data/new.toml; removed: notebooks/01_a.ipynb" in problem)


def test_publish_refuses_a_run_that_does_not_stand_for_the_reproduction(checkout, run, monkeypatch):
    def refused(match, **kwargs):
        with pytest.raises(pub.PublishRefusedError, match=match):
            pub.publish(run, checkout, **kwargs)
        assert "old" in (checkout / "README.md").read_text() and not (checkout / pub.MANIFEST).exists()

    inputs = fingerprint(input_files("results", checkout))
    pub.write_run_record(run, [], inputs)
    refused("executed 0 of the checkout's 1 notebooks")
    for variable, value, match in (("FISHLAB_FAST", "1", "FISHLAB_FAST run"),
                                   ("FISHLAB_ROBOT", "my_robot.toml", "another robot or scaling"),
                                   ("FISHLAB_SCALING", "my_scaling.toml", "another robot or scaling"),
                                   ("FISHLAB_CLAIMS_MAP", "extended", "grid 'extended'")):  # fmt: skip
        monkeypatch.setenv(variable, value)
        pub.write_run_record(run, ["01_a.ipynb"], inputs)
        refused(match)
        monkeypatch.delenv(variable)
    pub.write_run_record(run, ["01_a.ipynb"], inputs)
    (checkout / "fishlab" / "a.py").write_text("x = 3\n")
    refused("changed since the run started")
    (run / pub.RUN_FILE).unlink()
    refused("no finished `fishlab reproduce` run")


def test_a_draft_is_published_only_on_request_and_the_record_says_so(checkout, run, monkeypatch):
    monkeypatch.setenv("FISHLAB_FAST", "1")
    pub.write_run_record(run, ["01_a.ipynb"], fingerprint(input_files("results", checkout)))
    pub.publish(run, checkout, draft=True)
    [problem] = pub.check_run(checkout)
    assert problem == "the README's results come from a FISHLAB_FAST run (shortened horizons)"
    (checkout / "notebooks" / "02_b.ipynb").write_text(_notebook(["y = 1"]))
    pub.write_run_record(run, ["01_a.ipynb"], fingerprint(input_files("results", checkout)))
    pub.publish(run, checkout, draft=True)
    missing = "the README's results come from a run without the notebooks ['02_b.ipynb']"
    assert pub.check_run(checkout)[0] == missing


def test_a_missing_block_or_figure_is_an_error(checkout, run):
    (run / "readme" / "nb_b.md").unlink()
    with pytest.raises(ValueError, match=r"README block\(s\) \['nb_b'\]"):
        pub.publish(run, checkout)
    (run / "readme" / "nb_b.md").write_text("b\n")
    (run / "figures" / "fig08_effort.png").unlink()
    with pytest.raises(ValueError, match=r"fig08_effort\.png"):
        pub.publish(run, checkout)
    assert "old" in (checkout / "README.md").read_text()


def test_readme_blocks_reject_a_broken_marker():
    with pytest.raises(ValueError, match="appears twice"):
        pub.readme_blocks("<!-- results: a -->\nx\n<!-- /results -->\n<!-- results: a -->\n<!-- /results -->")
    with pytest.raises(ValueError, match="without their end marker"):
        pub.readme_blocks("<!-- results: a -->\nx\n")
    assert pub.fill_blocks("<!-- results: a -->\n<!-- /results -->", {"a": "new\n"}) == (
        "<!-- results: a -->\nnew\n<!-- /results -->")


def test_a_readme_block_is_saved_under_the_results(tmp_path, monkeypatch):
    monkeypatch.setenv("FISHLAB_RESULTS", str(tmp_path))
    assert tables.save_readme_block("nb06_x", "  text\n\n") is None
    assert (tmp_path / "readme" / "nb06_x.md").read_text() == "text\n"
    with pytest.raises(ValueError, match="lower-case"):
        tables.save_readme_block("../x", "y")
    assert "FISHLAB_FAST run" in tables.run_caption("06", "x", fast=True)
    assert "FISHLAB_FAST" not in tables.run_caption("06", "x", fast=False)


# --- the README's tables ----------------------------------------------------------------------------
def _rows(case, bs, pid, seeds=2):
    return [{"case": case, "controller": c, "trials": seeds, "duration": 100.0, "position_error_m": p,
             "position_error_m_std": 0.01, "orientation_error_deg": 10.0, "orientation_error_deg_std": 1.0}
            for c, p in (("backstepping", bs), ("pid", pid))]  # fmt: skip


def test_the_references_table_names_where_pid_holds_the_position_closer():
    rows = _rows("paper", 0.05, 0.3) + _rows("figure-eight", 0.25, 0.18) + _rows("lawnmower", 0.04, 0.03)
    assert [x["case"] for x in tables.position_losses(rows)] == ["figure-eight", "lawnmower"]
    text = tables.readme_references_markdown(rows, "*caption*")
    assert text.startswith("*caption*\n\n| reference |")
    assert "| figure-eight | 2 x 100 s | 0.250 ± 0.010 | 0.180 ± 0.010 |" in text
    assert text.rstrip().endswith("figure-eight (backstepping 0.250 m, PID 0.180 m); lawnmower (backstepping "
                                  "0.040 m, PID 0.030 m).")  # fmt: skip
    assert "on every reference" in tables.readme_references_markdown(_rows("paper", 0.05, 0.3), "")


def test_the_ablation_table_pairs_the_controllers():
    keys = ("position_error_m", "orientation_error_deg", "steady_state_deg", "effort", "saturated")
    rows = [{"case": "earlier", "controller": c, **dict(zip(keys, v, strict=True))}
            for c, v in (("backstepping", (0.45, 24.0, 11.5, 225.0, 0.05)),
                         ("pid", (0.34, 56.0, 73.0, 166.0, 0.98)))]  # fmt: skip
    text = tables.readme_ablation_markdown(rows, "*c*")
    assert "| earlier | 0.45 / 0.34 | 24 / 56 | 11.5 / 73 | 225 / 166 | 5 % / 98 % |" in text
    with pytest.raises(ValueError, match="both controllers"):
        tables.readme_ablation_markdown(rows[:1], "")


def test_the_claims_map_block_counts_per_claim_and_facet():
    summary = [{"claim": "a", "key": "position_score", "reproduced": 3, "cells": 4, "errors": 0,
                "by_facet": {"C_M fixed, paper decay, full blade": (1, 2),
                             "c4 fixed, paper decay, full blade": (2, 2)},
                "table_i": "reproduced", "variant": "NOT reproduced",
                "references": {"Table I, identified K": "reproduced"}, "extra": 5}]  # fmt: skip
    text = tables.readme_claims_map_markdown(summary, "*c*")
    assert "| (a) position | 3 of 4 | reproduced | reproduced |" in text
    assert "| c4 fixed, paper decay, full blade | 2 / 2 |" in text
