"""The README says what the code does: its Quick start prints what it shows, and its table of
environment variables names every ``FISHLAB_*`` variable the code reads."""

import contextlib
import io
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text()


def _section(title: str) -> str:
    start = README.index(f"## {title}\n")
    end = README.find("\n## ", start + 1)
    return README[start:end]


def test_quick_start_prints_its_expected_output():
    section = _section("Quick start")
    code = re.search(r"```python\n(.*?)```", section, re.DOTALL).group(1)
    expected = re.search(r"Expected output.*?```text\n(.*?)```", section, re.DOTALL).group(1)
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(code, "README.md (Quick start)", "exec"), {})  # the README's own code
    assert out.getvalue() == expected, out.getvalue()
    # every printed number has its unit
    unit = re.compile(r"\s*(m|deg|mm/s|m/s\^2|rad/s\^2|rad s)\b")
    for line in expected.splitlines():
        for number in re.finditer(r"-?\d+\.\d+(e[+-]\d+)?", line):
            assert unit.match(line[number.end():]), (line, number.group(0))


def test_the_environment_table_names_every_variable_the_code_reads():
    table = _section("Environment variables")
    listed = set(re.findall(r"^\| `([A-Z_]+)` \|", table, re.MULTILINE))
    read = set()
    sources = [*(ROOT / "fishlab").rglob("*.py"), ROOT / "conftest.py", *(ROOT / "notebooks").glob("*.ipynb")]
    for path in sources:
        text = path.read_text()
        read |= set(re.findall(r"""environ(?:\.get\(|\[|\.setdefault\()\\?["']([A-Z_]+)\\?["']""", text))
        read |= set(re.findall(r'^[A-Z_]+_ENV = "([A-Z_]+)"', text, re.MULTILINE))  # fishlab.scaling.choice
    fishlab_vars = {v for v in read if v.startswith("FISHLAB_")}
    assert {"FISHLAB_ROBOT", "FISHLAB_SCALING", "FISHLAB_RESULTS", "FISHLAB_PORT"} <= fishlab_vars  # it scans
    assert fishlab_vars <= listed, sorted(fishlab_vars - listed)
    assert listed <= read | {"CC"}, sorted(listed - read)  # nothing listed that the code does not read
