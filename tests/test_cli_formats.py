"""plan-from-map's format options: --export px4,foxglove with --ros-distro, and their errors."""

from __future__ import annotations

import json

import yaml

from planner import cli


def test_export_px4_for_jazzy_and_foxglove(tmp_path):
    out = tmp_path / "plan"
    code = cli.main(["paper-mixed-v0", "--planner", "quintic", "--no-plots", "--quiet",
                     "--export", "px4,foxglove", "--ros-distro", "jazzy", "--out", str(out)])
    assert code == 0
    meta = yaml.safe_load((out / "export" / "px4" / "rosbag2_trajectory_setpoint" /
                           "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert (meta["version"], meta["storage_identifier"]) == (9, "mcap")
    report = json.loads((out / "report.json").read_text())
    assert set(report["exports"]) == {"px4", "foxglove"}
    assert report["exports"]["foxglove"]["files"] == ["export/foxglove/layout.json",
                                                      "export/foxglove/plan.mcap"]
    assert (out / "report.html").is_file()


def test_ros_distro_needs_the_px4_export(tmp_path, capsys):
    out = tmp_path / "plan"
    code = cli.main(["paper-mixed-v0", "--planner", "quintic", "--ros-distro", "humble",
                     "--out", str(out)])
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["plan-from-map: error: --ros-distro: applies to the PX4 bag: add --export "
                   "px4"]
    assert not out.exists()
    code = cli.main(["paper-mixed-v0", "--ros-distro", "iron", "--out", str(out)])
    assert code == 2 and "invalid choice: 'iron'" in capsys.readouterr().err
