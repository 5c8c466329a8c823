"""Convert CPHS2017 trials (Yamagami et al. 2019; github EmDash00/CPHS2017) to pilotsim's exchange format.

Reads the raw CSV files (columns time, realtime, ref, inp, dis, state) straight out of a git
directory of that repository (``fetch github:EmDash00/CPHS2017`` gives one; ``git show`` reads
it), keeps the first-order-plant pursuit trials with the multisine reference and disturbance
(``*_fo_r-sos+E_d-sos+O_*``, not the ``rst`` repeats), and writes one CSV per trial into OUT, as
../shared/data/cphs2017 does for subject dp: ft = ref, fd = dis, x = state, u = inp, e = ft - x,
with the experiment in the metadata (display pursuit, no motion), plant 1/s, stick gain 1 and the
last 40 s as the measurement window. The converted data of other subjects are not committed.

Run: python benchmarks/cphs2017_convert.py GIT_DIR OUT [--subjects ef,gy,...]
"""

from __future__ import annotations

import argparse
import io
import subprocess
from pathlib import Path

import numpy as np

ROOT = "analysis/CPHS_Upload/data"
PATTERN = "_fo_r-sos+E_d-sos+O_"


def trials(git_dir: str, subjects: list[str] | None = None) -> list[str]:
    names = subprocess.run(["git", "--git-dir", git_dir, "ls-tree", "-r", "--name-only", "HEAD", ROOT],
                           check=True, capture_output=True, text=True).stdout.split()
    out = [n for n in names if n.endswith(".csv") and PATTERN in n and "_rst" not in n]
    return [n for n in out if subjects is None or n.split("/")[-2] in subjects]


def convert(git_dir: str, path: str) -> str:
    raw = subprocess.run(["git", "--git-dir", git_dir, "show", f"HEAD:{path}"], check=True,
                         capture_output=True, text=True).stdout
    data = np.loadtxt(io.StringIO(raw), delimiter=",", comments="#")
    t, ref, inp, dis, state = data[:, 0], data[:, 2], data[:, 3], data[:, 4], data[:, 5]
    head = (f"# source: github EmDash00/CPHS2017 {path}\n# display: pursuit\n# motion: false\n# units: screen\n"
            "# controlled_element: 1/s\n# stick_gain: 1\n# measurement_window: 40.0\n")
    rows = np.column_stack([t, ref, dis, ref - state, state, inp])
    buf = io.StringIO()
    np.savetxt(buf, rows, delimiter=",", fmt="%.9g", header="t,ft,fd,e,x,u", comments="")
    return head + buf.getvalue()


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("git_dir")
    ap.add_argument("out")
    ap.add_argument("--subjects", help="comma-separated (default: all)")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    subjects = args.subjects.split(",") if args.subjects else None
    for path in trials(args.git_dir, subjects):
        subject, name = path.split("/")[-2:]
        (out / f"{subject}_{name}").write_text(convert(args.git_dir, path))
        print(f"{subject}_{name}")


if __name__ == "__main__":
    main()
