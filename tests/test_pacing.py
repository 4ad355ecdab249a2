"""tests/pacing.py: which scopes the workers beyond the first two may take."""

from __future__ import annotations

import pacing


def test_a_scope_is_unpaced_by_its_folder_its_module_or_its_module_s_functions() -> None:
    assert not pacing.is_paced("tests/sim/test_dissipation.py")  # folder
    assert not pacing.is_paced("tests/loop/test_closed_loop.py::TestPaperExperiment")  # module
    assert not pacing.is_paced("tests/faults/test_bad_config.py")  # its functions
    assert pacing.is_paced("tests/faults/test_bad_config.py::TestSimParameterChanges")  # not its classes
    assert pacing.is_paced("tests/loop/test_sim_node.py")
    assert pacing.is_paced("tests/hil/test_faults.py")  # and anything not named
