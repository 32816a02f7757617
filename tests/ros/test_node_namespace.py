"""Every node started with `-r __ns:=/robot2` (unicontact_bringup.graph: namespace=) has
the names of interfaces.md §3 under /robot2, without remaps (the nodes' names are
relative), and /diagnostics absolute. One process per node, all in one graph; the
root-namespace names are checked on the graphs of the node modules
(test_segmentation_node, test_planner_nodes, test_joint_command_node), and synthesis_node
in a namespace by test_planner_nodes."""

from __future__ import annotations

import pytest

pytest.importorskip("rclpy")
from helpers.ros_graph import check_node_names  # noqa: E402
from unicontact_bringup.graph import NodeGraph, config_file  # noqa: E402

NAMESPACE = "robot2"
NODES = [("unicontact_perception", "segmentation_node", "perception.yaml"),
         ("unicontact_planner", "inference_node", "planner.yaml"),
         ("unicontact_planner", "refinement_node", "planner.yaml"),
         ("unicontact_planner", "ik_node", "planner.yaml"),
         ("unicontact_control", "joint_command_node", "control.yaml"),
         ("unicontact_control", "sim_arm_driver", "control.yaml")]


@pytest.fixture(scope="module")
def graph(tmp_path_factory):
    with NodeGraph(log_dir=tmp_path_factory.mktemp("namespace")) as g:
        for package, executable, params in NODES:
            # the /**/ keys of the bringup params files reach a namespaced node
            g.add(package, executable, namespace=NAMESPACE, params_files=[config_file(params)])
        yield g
        codes = g.stop(timeout=10.0)
    assert all(code == 0 for code in codes.values()), codes


@pytest.mark.parametrize("node", [executable for _, executable, _ in NODES])
def test_node_names_are_under_its_namespace(graph, node):
    check_node_names(graph, node, NAMESPACE, timeout=120.0)
