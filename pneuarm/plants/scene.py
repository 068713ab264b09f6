"""How every plant's model looks: the sky, the floor's checker, the headlight, shadows off.

The arm's MJCF carries these (``FLOOR_ASSETS_XML``, ``SKY_XML``); a user's robot gets them when
it is compiled (:func:`dress`), so the viewer and the videos show every robot alike: a
gradient sky, a checker floor (a model without a floor gets one drawn at z = 0, never collided
with) and no shadows (the arm's light settings). Appearance only: no physical quantity of the
model changes, and no geom is added.
"""

from __future__ import annotations

import mujoco

SKY = dict(rgb1=[0.45, 0.55, 0.65], rgb2=[0.1, 0.1, 0.12], width=32, height=512)
FLOOR = dict(rgb1=[0.2, 0.3, 0.4], rgb2=[0.1, 0.2, 0.3], markrgb=[0.8, 0.8, 0.8], width=300, height=300)
FLOOR_REPEAT_PER_M = 5.0  # checker squares of 20 cm
FLOOR_REFLECTANCE = 0.2
HEADLIGHT = dict(diffuse=[0.5, 0.5, 0.5], ambient=[0.25, 0.25, 0.25], specular=[0.0, 0.0, 0.0])
FLOOR_NAME = "floor"


def _v(values) -> str:
    return " ".join(f"{x:g}" for x in values)


SKY_XML = (f'<texture name="sky" type="skybox" builtin="gradient" rgb1="{_v(SKY["rgb1"])}" '
           f'rgb2="{_v(SKY["rgb2"])}" width="{SKY["width"]}" height="{SKY["height"]}"/>')
FLOOR_ASSETS_XML = (
    f'<texture name="{FLOOR_NAME}" type="2d" builtin="checker" mark="edge" rgb1="{_v(FLOOR["rgb1"])}" '
    f'rgb2="{_v(FLOOR["rgb2"])}" markrgb="{_v(FLOOR["markrgb"])}" width="{FLOOR["width"]}" '
    f'height="{FLOOR["height"]}"/>\n'
    f'    <material name="{FLOOR_NAME}" texture="{FLOOR_NAME}" texuniform="true" '
    f'texrepeat="{FLOOR_REPEAT_PER_M:g} {FLOOR_REPEAT_PER_M:g}" reflectance="{FLOOR_REFLECTANCE:g}"/>')
"""The floor's texture and material (assets only: the renderers draw the plane,
``pneuarm.sim.render.add_floor``)."""


def _free_name(names, wanted: str) -> str:
    name, k = wanted, 1
    while name in names:
        name, k = f"{wanted}{k}", k + 1
    return name


def dress(spec: mujoco.MjSpec) -> mujoco.MjSpec:
    """Give ``spec`` (changed in place, and returned) the sky, the checker floor and the
    headlight of the arm, and turn shadows off: a sky if it has no skybox, the checker material
    ``floor`` on its floor (its first plane geom; without one, the renderers draw a floor at
    z = 0 with it)."""
    if not any(t.type == mujoco.mjtTexture.mjTEXTURE_SKYBOX for t in spec.textures):
        spec.add_texture(name=_free_name({t.name for t in spec.textures}, "sky"),
                         type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,
                         builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT, **SKY)
    tex = spec.add_texture(name=_free_name({t.name for t in spec.textures}, FLOOR_NAME),
                           type=mujoco.mjtTexture.mjTEXTURE_2D, builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
                           mark=mujoco.mjtMark.mjMARK_EDGE, **FLOOR)
    mat = spec.add_material(name=_free_name({m.name for m in spec.materials}, FLOOR_NAME),
                            texuniform=True, texrepeat=[FLOOR_REPEAT_PER_M] * 2, reflectance=FLOOR_REFLECTANCE)
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = tex.name
    plane = next((g for g in spec.worldbody.geoms if g.type == mujoco.mjtGeom.mjGEOM_PLANE), None)
    if plane is not None:  # else the renderers draw one with this material (no geom is added:
        plane.material, plane.rgba = mat.name, [1.0, 1.0, 1.0, 1.0]  # the geom ids stay)
    for light in spec.lights:
        light.castshadow = False
    for key, value in HEADLIGHT.items():
        setattr(spec.visual.headlight, key, value)
    return spec
