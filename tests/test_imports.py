"""Every import of the package names something that exists, including those inside functions.

The stages import lazily (a job imports only what it needs, for its start-up time), so a moved
or renamed function would otherwise fail only in the job that reaches it, in the middle of a run.
"""

from __future__ import annotations

import ast
import importlib

from conftest import REPO

TREES = ("src", "tests", "benchmarks", "scripts", "workflow")


def _imports():
    for tree in TREES:
        for path in sorted((REPO / tree).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("nnems"):
                    for alias in node.names:
                        yield path.relative_to(REPO), node.lineno, node.module, alias.name


def _missing(module: str, name: str) -> bool:
    target = importlib.import_module(module)
    if hasattr(target, name):
        return False
    try:
        importlib.import_module(f"{module}.{name}")  # a submodule imported by name
    except ModuleNotFoundError:
        return True
    return False


def test_every_imported_name_exists():
    imports = list(_imports())
    assert len(imports) > 300  # the walk found the tree
    missing = [f"{p}:{line}: {m} has no {n}" for p, line, m, n in imports if _missing(m, n)]
    assert not missing, "\n".join(missing)


def test_the_stage_modules_leave_the_slow_optional_imports_to_the_jobs_that_use_them():
    # A job's start is most of a short job: scikit-learn (about 0.7 s, the training's
    # baselines) and pvlib (about 0.5 s, the CEC cross-check of the panel fit) are imported
    # where they are used, not by every stage module. A fresh interpreter, so that what
    # other tests imported does not count.
    probe = (
        "import sys\n"
        "import nnems.stages.inputs, nnems.stages.learning, nnems.stages.opf\n"
        "import nnems.stages.simulation, nnems.stages.figures, nnems.closed_loop.dynamics\n"
        "print(sorted(m for m in ('sklearn', 'pvlib') if m in sys.modules))\n"
    )
    loaded = _printed_by_fresh_interpreter(probe)
    assert loaded == "[]"


def test_the_workflow_reads_the_formulations_without_importing_torch():
    # Snakemake imports nnems.learning.formulations to build the DAG (common.smk), at every
    # invocation, a single figure's target too: torch is about 1.3 s of that start. The
    # package imports its submodules on first use, and the formulations need none of torch.
    probe = (
        "import sys\n"
        "import nnems.learning, nnems.learning.formulations\n"
        "from nnems.learning.formulations import FORMULATIONS\n"
        "print('torch' in sys.modules)\n"
    )
    loaded = _printed_by_fresh_interpreter(probe)
    assert loaded == "False"


def test_the_learning_stage_imports_neither_the_opf_solver_nor_scipy_stats():
    # 21 learning jobs a run (training, the fixed-point study, the certificates, the
    # selection) read OPF datasets but solve none: cvxpy with HiGHS (about 0.3 s) and the
    # envelope's Latin hypercube, scipy.stats (about 0.4 s), belong to the OPF jobs.
    probe = (
        "import sys\n"
        "import nnems.stages.learning\n"
        "print(sorted(m for m in ('cvxpy', 'highspy', 'scipy.stats') if m in sys.modules))\n"
    )
    loaded = _printed_by_fresh_interpreter(probe)
    assert loaded == "[]"


def test_only_the_training_jobs_import_torch():
    # Loading a controller through torch was about 3 s of every case and month job with a
    # network, and of the learning stage's end (benchmarks/bench_controller_load.py); the
    # exported file carries its folded numpy network, and the stage module imports the
    # training stack inside train_models only.
    probe = (
        "import sys\n"
        "import nnems.stages.learning, nnems.stages.simulation\n"
        "import nnems.closed_loop.registry, nnems.closed_loop.quasi_static\n"
        "import nnems.closed_loop.fixed_point_study, nnems.learning.certification\n"
        "import nnems.learning.evaluation, nnems.learning.dataset, nnems.learning.export\n"
        "print('torch' in sys.modules)\n"
    )
    loaded = _printed_by_fresh_interpreter(probe)
    assert loaded == "False"


def test_a_job_reads_its_scenario_without_importing_jsonschema():
    # Every job reads its scenario's configuration (Job.from_snakemake) and none validates it:
    # the Snakefile has. jsonschema's import (about 80 ms) was in each of the 142 jobs' start.
    probe = (
        "import sys\n"
        f"sys.path.insert(0, {str(REPO / 'src')!r})\n"
        "from nnems.pipeline.config import config_hash, load_yaml, scenario_config\n"
        "from nnems.pipeline.config import validate_config\n"
        f"config = load_yaml({str(REPO / 'config.yaml')!r})\n"
        f"config['run']['scenarios_file'] = {str(REPO / 'config' / 'scenarios.yaml')!r}\n"
        "config_hash(scenario_config(config, 'paper'))\n"
        "before = 'jsonschema' in sys.modules\n"
        "validate_config(config)\n"
        "print(before, 'jsonschema' in sys.modules)\n"
    )
    assert _printed_by_fresh_interpreter(probe) == "False True"


def _printed_by_fresh_interpreter(probe: str) -> str:
    """What ``probe`` prints in a new Python process (what other tests imported does not count)."""
    import subprocess
    import sys

    return subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, check=True
    ).stdout.strip()
