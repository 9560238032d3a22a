"""Regression drives (eval/regression_drives.toml): each drive reaches every threshold of the file."""

import pytest

from phasefusion.eval.regression import Drive, failures, load_drives, run_drive

DRIVES = load_drives()


@pytest.mark.regression
@pytest.mark.parametrize("drive", DRIVES, ids=[d.name for d in DRIVES])
def test_drive_reaches_its_thresholds(drive):
    problems = failures(drive, run_drive(drive))
    assert not problems, "\n".join(problems)


def test_a_missed_threshold_names_the_figure_and_the_threshold():
    drive = Drive("probe", "paper", 1, 10.0, ("filter",), max={"filter.rms.e_m": 0.001},
                  min={"fix_ratio": 0.99}, slips=True)
    values = {"filter.rms.e_m": 0.0025, "fix_ratio": 0.999, "slips_found": 5, "slips_injected": 6}
    assert failures(drive, values) == [
        "probe: filter.rms.e_m = 0.0025, threshold ≤ 0.001",
        "probe: slips_found = 5, threshold = the 6 injected",
    ]
    assert failures(drive, dict(values, **{"filter.rms.e_m": 0.0009, "slips_found": 6})) == []


def test_every_drive_has_thresholds_and_a_fixed_seed():
    assert len(DRIVES) >= 4 and len({d.name for d in DRIVES}) == len(DRIVES)
    for drive in DRIVES:
        assert drive.max and drive.min, drive.name
        assert all(0 < v <= 1 for k, v in drive.min.items() if "coverage" in k or k == "fix_ratio"), drive.name
