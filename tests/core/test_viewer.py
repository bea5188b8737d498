"""The viewer's ROS-free parts: decimation on stamps, URDF joints and their transforms."""

from __future__ import annotations

import math

import numpy as np
import pytest

from furuta_core.errors import InputError, ParameterError
from furuta_core.viewer import Decimator, joint_transform, urdf_joints

MS = 1_000_000

URDF = """<robot name="r">
  <link name="a"/><link name="b"/><link name="c"/>
  <joint name="j1" type="revolute"><parent link="a"/><child link="b"/>
    <origin xyz="0 0 0.3" rpy="0 0 0"/><axis xyz="0 0 2"/></joint>
  <joint name="j2" type="continuous"><parent link="b"/><child link="c"/>
    <origin xyz="0.2 0 0" rpy="0 0 1.5707963267948966"/><axis xyz="-1 0 0"/></joint>
</robot>"""


def _rotate(q: tuple[float, float, float, float], v: np.ndarray) -> np.ndarray:
    x, y, z, w = q
    u = np.array([x, y, z])
    return 2 * u.dot(v) * u + (w * w - u.dot(u)) * v + 2 * w * np.cross(u, v)


def test_decimator_keeps_one_sample_per_interval_on_the_stamp_grid() -> None:
    d = Decimator(100.0)
    stamps = [1_000 * MS + k * MS for k in range(1000)]      # 1 s at 1 kHz
    kept = [s for s in stamps if d.accept(s)]
    assert len(kept) == 100
    assert np.all(np.diff(kept) == 10 * MS)
    assert d.passed == 100 and d.dropped == 900
    # the same stamps on another topic keep the same samples
    other = Decimator(100.0)
    assert [s for s in stamps if other.accept(s)] == kept


def test_a_stamp_from_the_future_does_not_silence_the_view() -> None:
    d = Decimator(100.0)
    assert d.accept(1_000 * MS)
    assert d.accept(10**18)                 # hostile or restarted publisher
    assert d.accept(1_010 * MS)             # the loop's next interval still passes
    assert not d.accept(1_011 * MS)


def test_decimator_refuses_a_rate_that_is_not_positive() -> None:
    with pytest.raises(ParameterError, match='rate'):
        Decimator(0.0)


def test_urdf_joints_and_transforms_follow_the_axis_and_origin() -> None:
    j1, j2 = urdf_joints(URDF)
    assert (j1.name, j1.parent, j1.child, j1.axis) == ('j1', 'a', 'b', (0.0, 0.0, 1.0))
    xyz, q = joint_transform(j1, math.pi / 2)
    assert xyz == (0.0, 0.0, 0.3)
    np.testing.assert_allclose(_rotate(q, np.array([1.0, 0, 0])), [0, 1, 0], atol=1e-12)
    # origin yaw 90 deg, then +0.3 rad about -x of the joint frame
    _, q2 = joint_transform(j2, 0.3)
    got = _rotate(q2, np.array([0.0, 0, 1]))
    # about -x: z tilts towards +y of the joint frame, which the yaw turns to -x
    np.testing.assert_allclose(got, [-math.sin(0.3), 0, math.cos(0.3)], atol=1e-12)
    assert math.isclose(sum(c * c for c in q2), 1.0)


@pytest.mark.parametrize('text, reason', [
    ('<robot', 'not valid XML'),
    ('<model/>', 'not <robot>'),
    ('<robot><joint name="j" type="prismatic"><parent link="a"/><child link="b"/></joint>'
     '</robot>', 'prismatic'),
    ('<robot><joint name="j" type="fixed"><parent link="a"/></joint></robot>', 'child'),
    ('<robot><joint name="j" type="revolute"><parent link="a"/><child link="b"/>'
     '<axis xyz="0 0 0"/></joint></robot>', 'zero vector'),
    ('<robot><joint name="j" type="revolute"><parent link="a"/><child link="b"/>'
     '<origin xyz="0 nan 0"/></joint></robot>', 'finite'),
])
def test_bad_urdf_is_refused_with_the_reason(text: str, reason: str) -> None:
    with pytest.raises(ParameterError, match=reason):
        urdf_joints(text)


def test_non_finite_angle_has_no_transform() -> None:
    j1, _ = urdf_joints(URDF)
    with pytest.raises(InputError):
        joint_transform(j1, math.nan)
