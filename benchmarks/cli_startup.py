"""How long the programs take to answer ``--help`` and ``--version``, and whether torch loads.

Each command runs ``--repeat`` times in a fresh interpreter; the table gives the fastest and
the median wall time, and whether the process imported torch (it must not, for these: the
learners, presets and keys of ``--help`` come from torch-free modules). Two references run
the same way: the bare interpreter (``python -c pass``) and ``python -c "import torch"``, so a
row reads in seconds and as a ratio to importing torch. Time it on a quiet machine: other
processes stretch every number (the load average is printed with the machine).

    python benchmarks/cli_startup.py                 # 5 runs of each
    python benchmarks/cli_startup.py --repeat 1 --no-reference
    python benchmarks/cli_startup.py --checkout ../main  # another checkout's programs
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# Runs a program's entry point in this interpreter and reports whether torch got imported.
_PROBE = """
import runpy, sys
sys.argv = {argv!r}
try:
    runpy.run_path({script!r}, run_name="__main__")
except SystemExit:
    pass
sys.stderr.write("torch imported: %s\\n" % ("torch" in sys.modules))
"""

COMMANDS = (
    ("train.py", "--help"),
    ("train.py", "--version"),
    ("evaluate.py", "--help"),
    ("reproduce.py", "--help"),
)


def _time(argv: list[str], repeat: int, root: Path) -> tuple[list[float], str]:
    """Wall times of ``argv`` run ``repeat`` times in ``root``, and the last run's stderr."""
    env = {**os.environ, "PYTHONPATH": str(root)}
    times, err = [], ""
    for _ in range(repeat):
        start = time.perf_counter()
        out = subprocess.run(argv, cwd=root, env=env, capture_output=True, text=True, check=False)
        times.append(time.perf_counter() - start)
        err = out.stderr
    return times, err


def measure(repeat: int, reference: bool, root: Path = ROOT) -> list[dict[str, object]]:
    """One row per command: ``command``, ``best_s``, ``median_s``, ``torch`` (imported).

    Args:
        repeat: Runs of each command.
        reference: Time ``python -c pass`` and ``import torch`` too.
        root: The checkout whose programs run.
    """
    rows: list[dict[str, object]] = []
    if reference:
        for label, code in (
            ("python -c pass", "pass"),
            ("python -c 'import torch'", "import torch"),
        ):
            times, _ = _time([sys.executable, "-c", code], repeat, root)
            rows.append(
                {
                    "command": label,
                    "best_s": min(times),
                    "median_s": statistics.median(times),
                    "torch": code == "import torch",
                }
            )
    for script, flag in COMMANDS:
        probe = _PROBE.format(argv=[script, flag], script=str(root / script))
        times, err = _time([sys.executable, "-c", probe], repeat, root)
        rows.append(
            {
                "command": f"python {script} {flag}",
                "best_s": min(times),
                "median_s": statistics.median(times),
                "torch": "torch imported: True" in err,
            }
        )
    return rows


def machine() -> str:
    """The machine, as the table's caption names it."""
    load = " ".join(f"{x:.2f}" for x in os.getloadavg()) if hasattr(os, "getloadavg") else "?"
    return (
        f"{platform.node()}: {platform.processor() or platform.machine()}, "
        f"{os.cpu_count()} cores, Python {platform.python_version()}, load average {load}"
    )


def main() -> None:
    """Print the markdown table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5, help="runs of each command")
    parser.add_argument(
        "--no-reference", action="store_true", help="skip the interpreter and torch references"
    )
    parser.add_argument(
        "--checkout", type=Path, default=ROOT, help="the checkout whose programs run"
    )
    args = parser.parse_args()
    rows = measure(args.repeat, not args.no_reference, args.checkout.resolve())
    torch_s = next((r["median_s"] for r in rows if r["command"].endswith("'import torch'")), None)
    print(f"{machine()}; {args.repeat} runs each; checkout {args.checkout.resolve()}\n")
    print("| command | best (s) | median (s) | / import torch | imports torch |")
    print("|---|---:|---:|---:|---|")
    for r in rows:
        ratio = f"{r['median_s'] / torch_s:.2f}" if torch_s else "-"
        print(
            f"| {r['command']} | {r['best_s']:.3f} | {r['median_s']:.3f} | {ratio} | "
            f"{'yes' if r['torch'] else 'no'} |"
        )


if __name__ == "__main__":
    main()
