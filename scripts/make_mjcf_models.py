"""Write the project's MJCF models of the iiwa 14 (``urdf/mjcf/``) from its URDF, the way MuJoCo Menagerie
lays out an arm: bodies ``link1`` … ``link7`` with joints ``joint1`` … ``joint7``, a site
``attachment_site`` at the flange, the actuators the robot is driven through, and a ``home`` keyframe.

* ``iiwa14_position.xml``: seven ``general`` position actuators, gain 2000 N m/rad and bias
  (0, −2000, −200) (a stiffness and a damping, as the Menagerie's iiwa 14 has them), ctrl ranges at the
  joint limits, the ``implicitfast`` integrator their damping needs at 1 ms.
* ``iiwa14_motor.xml``: seven ``motor`` actuators with gear 100 and ctrl ranges of ±(torque limit)/100,
  the joints named as in the URDF (``iiwa_joint_1`` …).

The masses, inertias, joint axes, limits and link offsets are the URDF's (``urdf/iiwa14.urdf``), as MuJoCo
compiles them. Run ``python scripts/make_mjcf_models.py`` after changing the URDF.
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
URDF = ROOT / "urdf" / "iiwa14.urdf"
OUT = ROOT / "urdf" / "mjcf"
TORQUE_LIMITS = (320.0, 320.0, 176.0, 176.0, 110.0, 40.0, 40.0)  # N m, the URDF's <limit effort>
HOME = (0.0, 0.5, 0.0, -1.2, 0.0, 0.9, 0.0)  # conf/robot/iiwa14.yaml's home
GEAR = 100.0


def _numbers(values) -> str:
    return " ".join(f"{float(v):.10g}" for v in values)


def _arm(model, joint_name, indent: str = "  ") -> list[str]:
    """The nested bodies of the compiled URDF model as MJCF lines (link i carries joint i)."""
    lines, depth = [], 0
    for body in range(1, model.nbody):
        name = model.body(body).name
        if name == "iiwa_link_ee":  # the flange: a site on link 7, where Menagerie puts its attachment site
            pad = indent * (depth + 2)
            lines.append(
                f'{pad}<site name="attachment_site" pos="{_numbers(model.body_pos[body])}" quat="{_numbers(model.body_quat[body])}"/>'
            )
            continue
        pad = indent * (depth + 2)
        index = name.rsplit("_", 1)[-1]
        label = "base" if index == "0" else f"link{index}"
        lines.append(f'{pad}<body name="{label}" pos="{_numbers(model.body_pos[body])}" quat="{_numbers(model.body_quat[body])}">')
        lines.append(
            f'{pad}{indent}<inertial mass="{model.body_mass[body]:.10g}" pos="{_numbers(model.body_ipos[body])}" '
            f'quat="{_numbers(model.body_iquat[body])}" diaginertia="{_numbers(model.body_inertia[body])}"/>'
        )
        if model.body_jntnum[body]:
            joint = model.body_jntadr[body]
            lines.append(
                f'{pad}{indent}<joint name="{joint_name(int(index))}" axis="{_numbers(model.jnt_axis[joint])}" '
                f'range="{_numbers(model.jnt_range[joint])}"/>'
            )
        # a sphere to draw the joint (no contact: the task has none; the plant draws the links)
        lines.append(f'{pad}{indent}<geom type="sphere" size="0.06" contype="0" conaffinity="0" mass="0" rgba="1 0.42 0.04 1"/>')
        depth += 1
    for level in reversed(range(depth)):
        lines.append(f"{indent * (level + 2)}</body>")
    return lines


def write(kind: str) -> Path:
    """Write ``iiwa14_<kind>.xml`` (kind: position or motor) and return its path."""
    spec = mujoco.MjSpec.from_file(str(URDF))
    spec.compiler.fusestatic = False  # keep the base and the flange link as bodies
    model = spec.compile()
    joints = [model.joint(j) for j in range(model.njnt)]
    if kind == "position":
        joint_name = lambda i: f"joint{i}"  # noqa: E731
        defaults = [
            '    <default class="iiwa">',
            '      <general gaintype="fixed" biastype="affine" gainprm="2000" biasprm="0 -2000 -200"/>',
            "    </default>",
        ]
        actuators = [
            f'    <general name="actuator{i + 1}" class="iiwa" joint="{joint_name(i + 1)}" ctrlrange="{_numbers(j.range)}"/>'
            for i, j in enumerate(joints)
        ]
        option, ctrl = '  <option integrator="implicitfast"/>', f' ctrl="{_numbers(HOME)}"'
    else:
        joint_name = lambda i: f"iiwa_joint_{i}"  # noqa: E731
        defaults = ['    <default class="iiwa">', f'      <motor gear="{GEAR:g}"/>', "    </default>"]
        actuators = [
            f'    <motor name="motor{i + 1}" class="iiwa" joint="{joint_name(i + 1)}" ctrlrange="{-limit / GEAR:g} {limit / GEAR:g}"/>'
            for i, limit in enumerate(TORQUE_LIMITS)
        ]
        option, ctrl = "", ""
    lines = [
        f"<!-- The KUKA LBR iiwa 14 R820 with {kind} actuators, written by scripts/make_mjcf_models.py from urdf/iiwa14.urdf. -->",
        f'<mujoco model="iiwa14_{kind}">',
        '  <compiler angle="radian" autolimits="true"/>',
        *([option] if option else []),
        "  <default>",
        *defaults,
        "  </default>",
        "  <worldbody>",
        *_arm(model, joint_name),
        "  </worldbody>",
        "  <actuator>",
        *actuators,
        "  </actuator>",
        "  <keyframe>",
        f'    <key name="home" qpos="{_numbers(HOME)}"{ctrl}/>',
        "  </keyframe>",
        "</mujoco>",
        "",
    ]
    OUT.mkdir(parents=True, exist_ok=True)
    path = OUT / f"iiwa14_{kind}.xml"
    path.write_text("\n".join(lines))
    check = mujoco.MjModel.from_xml_path(str(path))  # it compiles, with the URDF's mass
    assert np.isclose(check.body_subtreemass[0], model.body_subtreemass[0]), (check.body_subtreemass[0], model.body_subtreemass[0])
    return path


if __name__ == "__main__":
    for kind in ("position", "motor"):
        print(write(kind))
