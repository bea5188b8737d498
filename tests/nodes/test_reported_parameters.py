"""The bag stores the parameters the nodes report, and every change they announce."""

from __future__ import annotations

import json
from pathlib import Path

import yaml
from rclpy.parameter import Parameter

from furuta_bringup.bagio import _parameters
from furuta_bringup.recorder_node import NODE_PARAMETERS_KEY, RecorderNode
from furuta_control.controller_node import ControllerNode
from furuta_core.params import paper_defaults

from .conftest import Harness


def test_the_recorder_stores_what_the_nodes_report_and_their_changes(
        harness: Harness, tmp_path: Path) -> None:
    bag = tmp_path / 'bag'
    # the controller runs with an arm_hold its launcher did not mean (run_info says 0.05)
    controller = harness.add(ControllerNode, parameter_overrides=[
        Parameter('arm_hold', value=0.2)])
    run_info = json.dumps({'parameters': {'controller': {'arm_hold': 0.05}}})
    recorder = harness.add(RecorderNode, parameter_overrides=[
        Parameter('bag_path', value=str(bag)), Parameter('run_info', value=run_info)])
    assert harness.spin_until(lambda: recorder.reported.complete, timeout=30.0)
    reported = recorder.reported.at_start['controller']
    assert reported['arm_hold'] == 0.2
    declared = paper_defaults()['controller']
    # None: declared without a value (an empty array such as gain: L from the design)
    assert {k: [] if v is None else v for k, v in reported.items()
            if k in declared and k != 'arm_hold'} == {
        k: v for k, v in declared.items() if k != 'arm_hold'}
    # a run-time change is announced and kept, in order
    assert controller.set_parameters([Parameter('arm_hold', value=0.3)])[0].successful
    assert controller.set_parameters([Parameter('arm_hold', value=0.4)])[0].successful
    assert harness.spin_until(lambda: len(recorder.reported.changes) >= 2, timeout=10.0)
    assert [(c['node'], c['name'], c['value']) for c in recorder.reported.changes] == [
        ('controller', 'arm_hold', 0.3), ('controller', 'arm_hold', 0.4)]
    recorder.close()
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())
    stored = json.loads(meta['rosbag2_bagfile_information']['custom_data'][NODE_PARAMETERS_KEY])
    assert stored['at_start']['controller']['arm_hold'] == 0.2
    assert stored['unanswered'] == [] and stored['dropped_changes'] == 0
    # the bag reader takes the node's value over run_info's, and says they differ
    unknowns: list[str] = []
    merged = _parameters(json.loads(run_info), stored, unknowns)
    assert merged['controller']['arm_hold'] == 0.2
    assert any('controller.arm_hold: reported 0.2, run_info 0.05' in u for u in unknowns)


def test_a_node_that_never_answers_is_named() -> None:
    unknowns: list[str] = []
    merged = _parameters({'parameters': {'driver': {'port': '/dev/ttyACM0'}}},
                         {'at_start': {}, 'changes': [], 'unanswered': ['driver']}, unknowns)
    assert merged == {'driver': {'port': '/dev/ttyACM0'}}
    assert unknowns == ["driver did not report its parameters: run_info's are used"]
