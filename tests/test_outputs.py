"""Writing outputs: the shared inputs' copies into a scenario."""

from __future__ import annotations

import os

from nnems.pipeline.outputs import copy_shared_input


def test_a_scenarios_copy_of_a_shared_input_has_its_own_modification_time(tmp_path):
    # Snakemake touches a job's outputs and requires them newer than every input: touching a
    # scenario's file must not change the shared one (a hard link did, and the job failed when
    # the touches straddled a clock tick).
    shared = tmp_path / "shared" / "network.json"
    shared.parent.mkdir()
    shared.write_text('{"buses": 44}')
    os.utime(shared, ns=(1_000_000_000, 1_000_000_000))
    target = tmp_path / "paper" / "network" / "network.json"
    target.parent.mkdir(parents=True)
    copy_shared_input(shared, target)
    assert target.read_text() == '{"buses": 44}'
    assert not os.path.samefile(shared, target)
    os.utime(target, ns=(2_000_000_000, 2_000_000_000))
    assert shared.stat().st_mtime_ns == 1_000_000_000
    assert sorted(p.name for p in target.parent.iterdir()) == ["network.json"]  # no temp left
