"""The launch files of unicontact_bringup, executed with small recording stand-ins for
`launch`, `launch_ros` and `ament_index_python` (not installed here): every Node takes the
`namespace` launch argument, the planner keeps its distributed / in_process split, the
top-level unicontact.launch.py includes exactly the three others with namespace (and mode,
sim) forwarded, and every parameters file a launch file names exists in config/."""

from __future__ import annotations

import importlib.util
import sys
import types
from pathlib import Path

import pytest

BRINGUP = Path(__file__).resolve().parents[2] / "src" / "unicontact_bringup"
LAUNCH_DIR, CONFIG_DIR = BRINGUP / "launch", BRINGUP / "config"
SHARE = Path("/share/unicontact_bringup")  # what the stand-in ament index answers


class Recorded:
    """An action, substitution or condition: its positional and keyword arguments."""

    def __init__(self, *args, **kwargs) -> None:
        self.args, self.kwargs = args, kwargs

    def __repr__(self) -> str:
        return f"{type(self).__name__}{self.args}{self.kwargs}"


class LaunchDescription(Recorded):
    @property
    def entities(self) -> list:
        return list(self.args[0]) if self.args else []


class DeclareLaunchArgument(Recorded):
    @property
    def name(self) -> str:
        return self.args[0]


class IncludeLaunchDescription(Recorded):
    pass


class LaunchConfiguration(Recorded):
    def __eq__(self, other) -> bool:
        return isinstance(other, LaunchConfiguration) and self.args == other.args

    __hash__ = None


class PythonLaunchDescriptionSource(Recorded):
    pass


class IfCondition(Recorded):
    pass


class LaunchConfigurationEquals(Recorded):
    pass


class Node(Recorded):
    pass


def _module(name: str, **attrs) -> types.ModuleType:
    module = types.ModuleType(name)
    module.__dict__.update(attrs)
    return module


@pytest.fixture
def stand_ins(monkeypatch):
    modules = {
        "launch": _module("launch", LaunchDescription=LaunchDescription),
        "launch.actions": _module("launch.actions", DeclareLaunchArgument=DeclareLaunchArgument,
                                  IncludeLaunchDescription=IncludeLaunchDescription),
        "launch.substitutions": _module("launch.substitutions",
                                        LaunchConfiguration=LaunchConfiguration),
        "launch.conditions": _module("launch.conditions", IfCondition=IfCondition,
                                     LaunchConfigurationEquals=LaunchConfigurationEquals),
        "launch.launch_description_sources": _module(
            "launch.launch_description_sources",
            PythonLaunchDescriptionSource=PythonLaunchDescriptionSource),
        "launch_ros": _module("launch_ros"),
        "launch_ros.actions": _module("launch_ros.actions", Node=Node),
        "ament_index_python": _module("ament_index_python"),
        "ament_index_python.packages": _module(
            "ament_index_python.packages",
            get_package_share_directory=lambda package: str(SHARE.parent / package)),
    }
    for name, module in modules.items():
        monkeypatch.setitem(sys.modules, name, module)


def describe(name: str) -> LaunchDescription:
    spec = importlib.util.spec_from_file_location(f"launch_file_{name.split('.')[0]}",
                                                  LAUNCH_DIR / name)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    description = module.generate_launch_description()
    assert isinstance(description, LaunchDescription)
    return description


def of_type(description: LaunchDescription, cls) -> list:
    return [e for e in description.entities if isinstance(e, cls)]


def parameters_files(node: Node) -> list[Path]:
    return [Path(p) for p in node.kwargs.get("parameters", []) if isinstance(p, (str, Path))]


NODE_FILES = {"perception.launch.py": {"segmentation_node"},
              "planner.launch.py": {"synthesis_node", "inference_node", "refinement_node",
                                    "ik_node"},
              "control.launch.py": {"joint_command_node", "sim_arm_driver"}}


@pytest.mark.parametrize("name", sorted(NODE_FILES))
def test_every_node_takes_the_namespace_argument(stand_ins, name):
    description = describe(name)
    assert "namespace" in {a.name for a in of_type(description, DeclareLaunchArgument)}
    nodes = of_type(description, Node)
    assert {n.kwargs["executable"] for n in nodes} == NODE_FILES[name]
    for node in nodes:
        assert node.kwargs.get("namespace") == LaunchConfiguration("namespace"), node
        assert node.kwargs["name"] == node.kwargs["executable"]   # the params files' keys
        files = parameters_files(node)
        assert files, f"{node.kwargs['executable']} gets no parameters file"
        for path in files:
            assert path.parent == SHARE / "config", path
            assert (CONFIG_DIR / path.name).is_file(), f"{path.name} not in config/"


def test_planner_keeps_the_distributed_in_process_split(stand_ins):
    description = describe("planner.launch.py")
    mode = next(a for a in of_type(description, DeclareLaunchArgument) if a.name == "mode")
    assert mode.kwargs["default_value"] == "distributed"
    assert set(mode.kwargs["choices"]) == {"distributed", "in_process"}
    by_name = {n.kwargs["executable"]: n for n in of_type(description, Node)}
    synthesis = by_name.pop("synthesis_node")
    assert "condition" not in synthesis.kwargs           # runs in both modes, with mode passed
    assert {"mode": LaunchConfiguration("mode")} in synthesis.kwargs["parameters"]
    for stage in by_name.values():                        # only in distributed mode
        condition = stage.kwargs["condition"]
        assert isinstance(condition, LaunchConfigurationEquals)
        assert condition.args == ("mode", "distributed")


def test_top_level_includes_the_three_with_namespace_forwarded(stand_ins):
    description = describe("unicontact.launch.py")
    declared = {a.name for a in of_type(description, DeclareLaunchArgument)}
    assert {"namespace", "mode", "sim"} <= declared
    assert not of_type(description, Node)
    included = {}
    for include in of_type(description, IncludeLaunchDescription):
        source = include.args[0]
        assert isinstance(source, PythonLaunchDescriptionSource)
        path = Path(source.args[0])
        assert path.parent == SHARE / "launch" and (LAUNCH_DIR / path.name).is_file(), path
        included[path.name] = dict(include.kwargs["launch_arguments"])
    assert set(included) == set(NODE_FILES)
    for name, arguments in included.items():
        assert arguments["namespace"] == LaunchConfiguration("namespace"), name
        # what it forwards, the included file declares
        declared_there = {a.name for a in of_type(describe(name), DeclareLaunchArgument)}
        assert set(arguments) <= declared_there, (name, arguments)
    assert included["planner.launch.py"]["mode"] == LaunchConfiguration("mode")
    assert included["control.launch.py"]["sim"] == LaunchConfiguration("sim")


def test_setup_installs_every_launch_and_config_file():
    setup = (BRINGUP / "setup.py").read_text()
    assert '"/launch", glob("launch/*.py")' in setup and '"/config", glob("config/*.yaml")' in setup
    assert (LAUNCH_DIR / "unicontact.launch.py").is_file()
