import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def ruff(*args):
    return subprocess.run(
        [sys.executable, "-m", "ruff", *args], cwd=ROOT, capture_output=True, text=True
    )


def test_ruff_lint_is_clean():
    out = ruff("check", "--output-format", "concise", ".")
    assert out.returncode == 0, out.stdout + out.stderr


def test_ruff_format_is_clean():
    out = ruff("format", "--check", ".")
    assert out.returncode == 0, out.stdout + out.stderr


def test_ci_runs_the_readme_test_command():
    readme = (ROOT / "README.md").read_text()
    ci = (ROOT / ".ci" / "run").read_text()
    assert "<!-- ci:test-command -->" in readme and "ci:test-command" in ci
    block = readme.split("<!-- ci:test-command -->", 1)[1].split("```")[1]
    assert "pytest" in block and "-c constraints.txt" in block


@pytest.mark.slow  # it checks the whole package; CI runs mypy as its own step
def test_mypy_is_clean():
    # [tool.mypy] in pyproject.toml: basic mode on deepnoma/, with the pydantic plugin.
    out = subprocess.run([sys.executable, "-m", "mypy"], cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr
