"""The run's spec: what it refuses, and that each node gets exactly the parameters it declares."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from servo_sil.errors import SilError
from servo_sil.graph.prepare import run_settings, write_launch_parameters
from servo_sil.graph.spec import GraphRun, resolve
from servo_sim.parameters import ParameterError


def run_of(tmp_path: Path, **options: object) -> GraphRun:
    return GraphRun(runs_root=tmp_path / "runs", bags_root=tmp_path / "bags", **options)


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"controller": "pid"}, "unknown controller 'pid'"),
        ({"case": "other"}, "unknown case 'other'"),
        ({"clock_mode": "fast"}, "unknown clock 'fast'"),
        ({"layout": "mixed"}, "unknown layout 'mixed'"),
        ({"respawn": True, "layout": "composed"}, "use it with --layout separate"),
        ({"switch_at": 1.0}, "--switch-at and --to go together"),
        ({"name": "a/b"}, "run name 'a/b'"),
        ({"overrides": {"inertia": -1.0}}, r"inertia must be > 0 kg m\^2, got -1"),
        ({"overrides": {"lookahead": 6000}}, r"lookahead must lie in \[1, 5000\]"),
        ({"duration": 1e6}, "steps"),
        ({"duration": 1e9}, r"duration must lie in \[0, 1e\+06\] s, got 1e\+09"),
        ({"external": ("smc",)}, "not a controller of this run"),
        ({"switch_at": 9.0, "switch_to": "smc", "duration": 1.0}, "outside the run"),
    ],
)
def test_bad_input_is_refused_before_anything_starts(
    tmp_path: Path, options: dict, message: str
) -> None:
    with pytest.raises((SilError, ParameterError), match=message):
        resolve(run_of(tmp_path, **options))
    assert not (tmp_path / "runs").exists()


def test_a_bag_folder_that_exists_is_refused(tmp_path: Path) -> None:
    (tmp_path / "bags" / "taken").mkdir(parents=True)
    with pytest.raises(SilError, match="exists already"):
        resolve(run_of(tmp_path, name="taken"))


@pytest.mark.ros
@pytest.mark.timeout(60)
def test_each_node_is_given_exactly_what_it_declares(tmp_path: Path) -> None:
    """The simulator, the reference and each controller, built from the run's parameter file:
    every parameter of its section is one it declares, every one it declares (but rclpy's own)
    is in its section, with the spec's value."""
    import rclpy

    from servo_control.nodes.base import ControllerNode
    from servo_sim.nodes.reference import ReferenceNode
    from servo_sim.nodes.simulator import ServoSimulatorNode

    overrides = {"inertia": 0.25, "gain_rate": 5000.0, "lookahead": 40}
    options = {"standby": ("dsmc",), "clock_mode": "realtime", "overrides": overrides}
    spec = resolve(run_of(tmp_path, **options))
    path = write_launch_parameters(spec, run_settings(spec, 7), tmp_path / "launch_params.yaml")
    sections = {
        k.lstrip("/"): v["ros__parameters"] for k, v in yaml.safe_load(path.read_text()).items()
    }
    rclpy.init(args=["--ros-args", "--params-file", str(path)])
    try:
        nodes = [ServoSimulatorNode(), ReferenceNode()]
        nodes += [ControllerNode(name) for name in spec.controllers]
        for node in nodes:
            given = sections[node.get_name()]
            declared = set(node._parameters) - {"start_type_description_service"}
            assert set(given) == declared, node.get_name()
            for name, value in given.items():
                assert node.get_parameter(name).value == value, (node.get_name(), name)
            node.destroy_node()
    finally:
        rclpy.try_shutdown()
    assert sections["servo_simulator"]["inertia"] == 0.25
    assert sections["asmc_controller"]["gain_rate"] == 5000.0
    assert sections["dsmc_controller"]["state_queue_depth"] == 1  # real time: the newest state
