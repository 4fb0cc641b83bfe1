"""The MJCF of one pushing scene (evf_rl.envs.push_model): what the physics is built from."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from evf_rl.envs.objects import catalogue
from evf_rl.envs.push_model import make_model_xml, object_mjcf


@pytest.mark.parametrize("oid", [0, 13])
def test_the_scene_carries_the_objects_parts_mass_and_friction(oid):
    spec = catalogue().objects[oid]
    model = mujoco.MjModel.from_xml_string(make_model_xml(spec, image_size=32))
    body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "object")
    # the shell's parts and the hidden weights together weigh what the spec says
    assert model.body_subtreemass[body] == pytest.approx(spec.mass + sum(m for *_, m in spec.weights), rel=1e-4)
    parts = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"object_part{k}") for k in range(len(spec.parts))]
    assert min(parts) >= 0 and np.allclose(model.geom_friction[parts, 0], spec.friction, atol=1e-6)
    assert model.vis.global_.offwidth == 64 == model.vis.global_.offheight  # the buffer is at least 64 px


def test_render_only_geoms_have_no_mass_contact_or_hidden_weights():
    spec = catalogue().objects[0]
    _, physical = object_mjcf(spec)
    assets, visual = object_mjcf(spec, prefix="a0_", physics=False)
    assert "weight0" in physical and "mass=" in physical
    assert "weight" not in visual and "mass=" not in visual and 'contype="0"' in visual
    assert visual.count("<geom") == len(spec.parts) and 'name="a0_part0"' in assets
