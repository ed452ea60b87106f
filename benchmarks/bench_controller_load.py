"""Time loading an exported controller in a fresh interpreter: the folded network the file
carries (no torch) against folding it through torch (a file without that entry).

Usage::

    python benchmarks/bench_controller_load.py [--repeats 7]
        [--model results/paper/models/central-soc_K20_h10_s0/model.pt]

Every closed-loop job (a 40 s case, a month) starts by loading its controller; before the
folded entry it imported torch to do so. The model's archive is copied once as it is and once
with the entry ``folded_network.npz`` left out (what other code's TorchScript file, or this
project's older exports, look like), and each copy is loaded ``--repeats`` times, alternating,
each time in a new interpreter (``python -c``, the import of numpy and the package included).
The medians [s] and their ratio are printed; the outputs of the two on the same inputs are
checked to be equal, bit for bit.
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

from nnems.learning.folded_mlp import FOLDED_FILE

PROBE = """
import json, sys, time
t0 = time.perf_counter()
import numpy as np
from nnems.learning.export import load_controller
controller = load_controller(sys.argv[1])
x = np.linspace(0.0, 1.0, controller.n_inputs)
y = controller(x)
print(json.dumps({"s": time.perf_counter() - t0, "torch": "torch" in sys.modules,
                  "y": y.tolist()}))
"""


def without_folded_entry(source: Path, target: Path) -> None:
    """A copy of the TorchScript archive without its folded network (entries byte for byte,
    stored uncompressed as torch writes them)."""
    with zipfile.ZipFile(source) as archive, zipfile.ZipFile(target, "w") as copy:
        for info in archive.infolist():
            if not info.filename.endswith(f"/extra/{FOLDED_FILE}"):
                copy.writestr(info, archive.read(info.filename))


def load_once(path: Path) -> dict:
    result = subprocess.run(
        [sys.executable, "-c", PROBE, str(path)], capture_output=True, text=True, check=True
    )
    return json.loads(result.stdout)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--model", type=Path, default=Path("results/paper/models/central-soc_K20_h10_s0/model.pt")
    )
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        with_entry = Path(folder) / "with_entry.pt"
        through_torch = Path(folder) / "through_torch.pt"
        shutil.copyfile(args.model, with_entry)
        without_folded_entry(args.model, through_torch)
        runs: dict[str, list[dict]] = {"folded entry": [], "through torch": []}
        for _ in range(args.repeats):
            runs["folded entry"].append(load_once(with_entry))
            runs["through torch"].append(load_once(through_torch))
    if runs["folded entry"][0]["y"] != runs["through torch"][0]["y"]:
        raise SystemExit("the two loads disagree on the same inputs")
    if any(r["torch"] for r in runs["folded entry"]):
        raise SystemExit("loading the folded entry imported torch")
    medians = {k: statistics.median(r["s"] for r in v) for k, v in runs.items()}
    for name, median in medians.items():
        imported = runs[name][0]["torch"]
        print(f"{name}: median {median:.3f} s over {args.repeats} (torch imported: {imported})")
    ratio = medians["through torch"] / medians["folded entry"]
    print(f"ratio (through torch / folded entry): {ratio:.2f}")


if __name__ == "__main__":
    main()
