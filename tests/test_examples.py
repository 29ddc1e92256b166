"""Smoke tests of the layer examples: each runs its `--smoke` configuration in-process and writes its PNG."""

import importlib.util
import pathlib

import pytest

EXAMPLES = pathlib.Path(__file__).resolve().parents[1] / "examples"


def _run(name: str, out: pathlib.Path) -> dict:
    spec = importlib.util.spec_from_file_location(f"example_{name}", EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.main([str(out), "--smoke"])


@pytest.mark.parametrize("name", [pytest.param("optimize_shape", marks=pytest.mark.slow),  # ~11 s
                                  pytest.param("learn_cages", marks=pytest.mark.slow),
                                  "learn_creases", "batch_fit_sharded"])
def test_example_runs_and_writes_its_picture(name, tmp_path):
    pytest.importorskip("optax")
    pytest.importorskip("matplotlib")
    result = _run(name, tmp_path)
    picture = tmp_path / f"{name}.png"
    assert picture.exists() and picture.stat().st_size > 10_000
    assert result["steps"] > 0 and result["seconds"] > 0
