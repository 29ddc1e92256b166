"""The README stays true: its API table lists exactly `ccjax.__all__`, and its Python snippets run."""

import os
import pathlib
import re
import textwrap

import pytest

import ccjax

ROOT = pathlib.Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def _section(title: str) -> str:
    start = README.index(f"\n## {title}\n")
    end = README.find("\n## ", start + 1)
    return README[start : end if end > 0 else None]


def test_api_table_lists_every_public_name_once():
    rows = [line for line in _section("API").splitlines() if line.startswith("| `")]
    named = []
    for row in rows:
        first_cell = row.split(" | ")[0]
        named += re.findall(r"`(?:ccjax\.)?([A-Za-z_][A-Za-z0-9_]*)", first_cell)
    assert sorted(set(named)) == sorted(named), "a name is listed twice in the README's API table"
    missing = sorted(set(ccjax.__all__) - set(named))
    extra = sorted(set(named) - set(ccjax.__all__))
    assert not missing, f"public names missing from the README's API table: {missing}"
    assert not extra, f"names in the README's API table that ccjax does not export: {extra}"


SNIPPETS = [textwrap.dedent(code) for code in re.findall(r"```python\n(.*?)```", README, flags=re.S)]


# A snippet that fits, projects or trains (seconds of compiles) runs with the slow tests; its API is exercised by
# the fit, project and layer tests.
SLOW_CALLS = ("fit_cage(", "fit_scan(", "project(", "optax.")


@pytest.mark.parametrize("index", [
    pytest.param(i, marks=pytest.mark.slow) if any(call in code for call in SLOW_CALLS) else i
    for i, code in enumerate(SNIPPETS)
])
def test_readme_snippet_runs(index, tmp_path):
    code = SNIPPETS[index]
    (tmp_path / "tests").symlink_to(ROOT / "tests")  # snippets name repository files relative to the root
    cwd = os.getcwd()
    os.chdir(tmp_path)  # and write their outputs here
    try:
        exec(compile(code, f"README snippet {index}", "exec"), {"__name__": "__readme__"})
    finally:
        os.chdir(cwd)
