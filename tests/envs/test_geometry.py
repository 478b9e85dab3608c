"""`surface_distance` on analytic primitives: unsigned by default, negative inside with `signed`."""

import mujoco
import numpy as np
import pytest

from vls.envs.geometry import surface_distance

XML = """<mujoco><worldbody>
  <geom name="box" type="box" size="0.1 0.05 0.02" pos="0 0 0"/>
  <geom name="ball" type="sphere" size="0.05" pos="1 0 0"/>
  <geom name="can" type="cylinder" size="0.03 0.1" pos="2 0 0"/>
  <geom name="rod" type="capsule" size="0.02 0.1" pos="3 0 0"/>
</worldbody></mujoco>"""


@pytest.fixture(scope="module")
def scene():
    m = mujoco.MjModel.from_xml_string(XML)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    return m, d


@pytest.mark.parametrize(("geom", "inside", "depth", "outside", "gap"), [
    ("box", [0.0, 0.0, 0.01], 0.01, [0.0, 0.0, 0.05], 0.03),       # 1 cm under the top face
    ("ball", [1.0, 0.0, 0.0], 0.05, [1.0, 0.0, 0.08], 0.03),
    ("can", [2.0, 0.0, 0.0], 0.03, [2.05, 0.0, 0.0], 0.02),
    ("rod", [3.0, 0.0, 0.1], 0.02, [3.0, 0.0, 0.15], 0.03),        # on the axis, at an end
])
def test_inside_a_primitive_is_minus_its_depth_only_when_signed(scene, geom, inside, depth,
                                                                 outside, gap):
    m, d = scene
    g = [m.geom(geom).id]
    pts = np.array([inside, outside])
    assert surface_distance(m, d, g, pts) == pytest.approx([depth, gap], abs=1e-9)
    assert surface_distance(m, d, g, pts, signed=True) == pytest.approx([-depth, gap],
                                                                          abs=1e-9)
