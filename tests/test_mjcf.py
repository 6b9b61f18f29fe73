"""MJCF models as people bring them (MuJoCo Menagerie's layout): the kinematics from the file, the plant
driven through the model's own actuators, joints paired by name or ``plant.joint_map``, and a plant that
does not follow its commands stopping the run."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
import torch

from baornn_torch.errors import ConfigError, ModelError, RunInterrupted
from baornn_torch.kinematics import PROJECT_ROOT, build_kinematics

mujoco = pytest.importorskip("mujoco")

from baornn_torch.plant import make_plant  # noqa: E402
from baornn_torch.plant.model import build_arm_model  # noqa: E402
from baornn_torch.plant.mujoco_plant import MuJoCoPlant  # noqa: E402

from .conftest import make_config, run_console  # noqa: E402

POSITION = PROJECT_ROOT / "urdf/mjcf/iiwa14_position.xml"
MOTOR = PROJECT_ROOT / "urdf/mjcf/iiwa14_motor.xml"
RCM_POINT = [0.55, 0.0, 0.35]
HOME = np.array([0.0, 0.5, 0.0, -1.2, 0.0, 0.9, 0.0])
MENAGERIE_NAMES = [f"joint{i}" for i in range(1, 8)]

#: a five-joint arm written for these tests, in the Menagerie's style (classes, a site at the flange), with
#: what a URDF cannot say: a tilted base, body quaternions and Euler angles, joints off their body's origin
TEST_ARM = """
<mujoco model="test_arm">
  <compiler angle="radian" autolimits="true"/>
  <option integrator="implicitfast"/>
  <default>
    <default class="arm">
      <joint axis="0 0 1" damping="0.5"/>
      <general gaintype="fixed" biastype="affine" gainprm="800" biasprm="0 -800 -80"/>
      <geom type="capsule" size="0.03" contype="0" conaffinity="0"/>
    </default>
  </default>
  <worldbody>
    <body name="base" pos="0.1 -0.05 0.02" quat="0.9659258 0 0 0.2588190" childclass="arm">
      <inertial mass="3" pos="0 0 0.05" diaginertia="0.02 0.02 0.01"/>
      <body name="l1" pos="0 0 0.15">
        <inertial mass="2" pos="0 0 0.1" diaginertia="0.02 0.02 0.005"/>
        <joint name="a1" range="-2.9 2.9"/>
        <body name="l2" pos="0 0.02 0.2" euler="1.5707963 0 0.3">
          <inertial mass="2" pos="0 0.1 0" diaginertia="0.02 0.005 0.02"/>
          <joint name="a2" pos="0 0 0.03" axis="0 1 0" range="-2 2"/>
          <body name="l3" pos="0.01 0.25 0" quat="0.7071068 0.7071068 0 0">
            <inertial mass="1.5" pos="0 0 0.08" diaginertia="0.01 0.01 0.003"/>
            <joint name="a3" range="-2.9 2.9"/>
            <body name="l4" pos="0 0 0.2" euler="-1.5707963 0 0">
              <inertial mass="1" pos="0 0.05 0" diaginertia="0.005 0.002 0.005"/>
              <joint name="a4" pos="0.01 0 0" axis="1 0 0" range="-2 2"/>
              <body name="l5" pos="0 0.15 0" euler="1.5707963 0.2 0">
                <inertial mass="0.5" pos="0 0 0.02" diaginertia="0.001 0.001 0.001"/>
                <joint name="a5" axis="0 0 1" range="-3 3"/>
                <site name="tool_mount" pos="0 0.01 0.04" quat="0.9238795 0 0.3826834 0"/>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <general name="act1" class="arm" joint="a1"/>
    <general name="act2" class="arm" joint="a2"/>
    <general name="act3" class="arm" joint="a3"/>
    <general name="act4" class="arm" joint="a4"/>
    <general name="act5" class="arm" joint="a5"/>
  </actuator>
  <keyframe>
    <key name="home" qpos="0 0.4 0 -0.8 0" ctrl="0 0.4 0 -0.8 0"/>
  </keyframe>
</mujoco>
"""


def _write(tmp_path, text, name="arm.xml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def _mujoco_points(path, site, poses):
    """MuJoCo's own FK: the site's position and every hinge's anchor (B, 3), (B, m, 3)."""
    model = mujoco.MjModel.from_xml_path(str(path))
    data = mujoco.MjData(model)
    sites, anchors = [], []
    for pose in poses:
        data.qpos[:] = pose
        mujoco.mj_kinematics(model, data)
        sites.append(data.site_xpos[model.site(site).id].copy())
        anchors.append(data.xanchor.copy())
    return np.array(sites), np.array(anchors)


# --- the kinematics from the file ----------------------------------------------------------------------


@pytest.mark.parametrize("backend", ["pk", "fused"])
def test_mjcf_kinematics_match_mujocos_own_fk_to_a_nanometre(tmp_path, backend):
    path = _write(tmp_path, TEST_ARM)
    kin = build_kinematics(path, end_link="tool_mount", tool_length=0.2, backend=backend)
    assert kin.joint_names == ["a1", "a2", "a3", "a4", "a5"]
    assert kin.lower.tolist() == [-2.9, -2, -2.9, -2, -3] and kin.upper.tolist() == [2.9, 2, 2.9, 2, 3]
    gen = torch.Generator().manual_seed(3)
    poses = kin.lower + (kin.upper - kin.lower) * torch.rand(20, 5, generator=gen, dtype=torch.float64)
    flange_mj, anchors_mj = _mujoco_points(path, "tool_mount", poses.numpy())
    pose = kin(poses)
    assert np.abs(pose.flange.numpy() - flange_mj).max() < 1e-9
    assert np.abs(pose.joints.numpy() - anchors_mj).max() < 1e-9  # P_j on each joint's axis, where MuJoCo anchors it
    # the tool: L along the site's z axis, as the site's frame turns it
    model = mujoco.MjModel.from_xml_path(str(path))
    data = mujoco.MjData(model)
    data.qpos[:] = poses[0].numpy()
    mujoco.mj_kinematics(model, data)
    axis = data.site_xmat[model.site("tool_mount").id].reshape(3, 3)[:, 2]
    assert np.abs(pose.tip[0].numpy() - (flange_mj[0] + 0.2 * axis)).max() < 1e-9


def test_the_shipped_iiwa_mjcf_is_the_urdfs_arm():
    urdf = build_kinematics("urdf/iiwa14.urdf", end_link="iiwa_link_ee")
    mjcf = build_kinematics(POSITION, end_link="attachment_site")
    poses = urdf.lower + (urdf.upper - urdf.lower) * torch.rand(10, 7, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    flange_mj, _ = _mujoco_points(POSITION, "attachment_site", poses.numpy())
    assert np.abs(mjcf(poses).flange.numpy() - flange_mj).max() < 1e-9
    # pk's URDF reader keeps the offsets in float32: the two files agree to its rounding
    assert float((mjcf(poses).tip - urdf(poses).tip).abs().max()) < 1e-7
    assert torch.equal(mjcf.lower, urdf.lower.to(mjcf.lower)) or float((mjcf.lower - urdf.lower).abs().max()) < 1e-6


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda t: t.replace('<joint name="a3" range="-2.9 2.9"/>', '<joint name="a3" type="ball"/>'), "joint 'a3' is a mjJNT_BALL"),
        (lambda t: t.replace('<joint name="a3" range="-2.9 2.9"/>', '<joint name="a3" limited="false"/>'), "joint 'a3' has no range"),
        (lambda t: t.replace('<joint name="a3" range="-2.9 2.9"/>', '<joint name="a3" range="-2.9 2.9" ref="0.1"/>'), "has ref=0.1"),
        (lambda t: t, "end link 'nowhere' is neither a body nor a site of arm.xml; it has: world, base, l1"),
        (lambda t: t.replace("</mujoco>", ""), "malformed MJCF"),
    ],
)
def test_an_mjcf_the_kinematics_cannot_model_is_one_line(tmp_path, edit, message):
    path = _write(tmp_path, edit(TEST_ARM))
    with pytest.raises(ModelError, match=message) as caught:
        build_kinematics(path, end_link="nowhere" if "nowhere" in message else "tool_mount")
    assert "\n" not in str(caught.value)


def test_an_mjcf_robot_without_velocity_limits_is_refused_where_dt_needs_them():
    from baornn_torch.experiment import build_experiment

    with pytest.raises(
        ConfigError, match=r"gives no joint velocity limits \(an MJCF has none\) and dt=0.01 enforces them: give robot.velocity_limit"
    ):
        build_experiment(_cfg("robot=iiwa14_mjcf", "robot.velocity_limit=null", "dt=0.01"))


# --- the plant drives the actuators the model has --------------------------------------------------


def _arm(path, names=MENAGERIE_NAMES, end="attachment_site", **options):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        arm = build_arm_model(path, names, end, 0.3, [0, 0, 1], 0.2, RCM_POINT, 0.005, 0.001, **options)
    return arm, [str(w.message) for w in caught]


def test_the_servo_fits_the_models_actuators(tmp_path):
    arm, said = _arm(POSITION)
    assert arm.drive.kind == "model" and not said
    assert arm.drive.stiffness.tolist() == [2000.0] * 7 and arm.drive.damping.tolist() == [200.0] * 7
    assert arm.keyframes is not None and np.allclose(arm.keyframes[0], HOME)
    arm, _ = _arm(MOTOR, names=[f"iiwa_joint_{i}" for i in range(1, 8)])
    assert arm.drive.kind == "motor" and arm.drive.scale.tolist() == [100.0] * 7
    arm, _ = _arm("urdf/iiwa14.urdf", names=[f"iiwa_joint_{i}" for i in range(1, 8)], end="iiwa_link_ee")
    assert arm.drive.kind == "applied"
    # the project's servo on a position-actuated model: its actuators disabled, in one line
    arm, said = _arm(POSITION, servo="project")
    assert arm.drive.kind == "applied"
    assert said == [
        "plant model iiwa14_position.xml: actuator(s) actuator1, actuator2, actuator3, actuator4, actuator5, actuator6, actuator7 "
        "disabled: plant.servo=project drives the joints with the project's servo (applied joint torques)"
    ]
    assert not arm.model.actuator_gainprm[:, 0].any() and not arm.model.actuator_biasprm.any()
    # a servo that does not fit the model
    with pytest.raises(
        ModelError, match=r"plant.servo=model needs a position actuator .* on every joint of iiwa14\.urdf; it has iiwa_joint_1: none"
    ):
        _arm("urdf/iiwa14.urdf", names=[f"iiwa_joint_{i}" for i in range(1, 8)], end="iiwa_link_ee", servo="model")
    with pytest.raises(ModelError, match=r"plant.servo must be one of \['auto', 'model', 'project'\], got 'pd'"):
        _arm(POSITION, servo="pd")
    # actuators of more than one kind: auto does not guess
    mixed = _write(
        tmp_path,
        POSITION.read_text().replace('<general name="actuator7" class="iiwa" joint="joint7"', '<motor name="actuator7" joint="joint7"'),
    )
    with pytest.raises(
        ModelError,
        match=r"plant.servo=auto: the actuators of arm.xml do not drive every joint one way \(joint1: position, .* joint7: motor\)",
    ):
        _arm(mixed)


def test_joints_are_paired_by_name_or_by_the_map_and_checked_by_fk():
    kin = build_kinematics("urdf/iiwa14.urdf", end_link="iiwa_link_ee", tool_length=0.3)
    options = dict(
        kinematics=kin,
        urdf="urdf/iiwa14.urdf",
        model=str(POSITION),
        end_frame="attachment_site",
        rcm_point=RCM_POINT,
        incision_radius=0.005,
        dt=0.01,
    )
    with pytest.raises(ModelError) as caught:
        make_plant("mujoco", **options)
    text = str(caught.value)
    assert (
        "the robot has iiwa_joint_1, iiwa_joint_2" in text and "the model's hinges are joint1, joint2" in text and "plant.joint_map" in text
    )
    plant = make_plant("mujoco", joint_map=MENAGERIE_NAMES, **options)
    assert plant.arm.joint_names == MENAGERIE_NAMES and plant.drive.kind == "model"
    plant = make_plant("mujoco", joint_map={f"iiwa_joint_{i}": f"joint{i}" for i in range(1, 8)}, **options)
    assert plant.arm.joint_names == MENAGERIE_NAMES
    swapped = MENAGERIE_NAMES[:]
    swapped[1], swapped[3] = swapped[3], swapped[1]
    with pytest.raises(
        ModelError,
        match=r"flange or tool tip is up to [\d.]+ mm from the kinematics' \(more than 1 mm; joints paired .*iiwa_joint_2→joint4",
    ):
        make_plant("mujoco", joint_map=swapped, **options)
    with pytest.raises(ModelError, match="plant.joint_map lists 6 joint"):
        make_plant("mujoco", joint_map=MENAGERIE_NAMES[:6], **options)


def _plant(path, names, end="attachment_site", **options):
    arm, _ = _arm(path, names=names, end=end, **options)
    return MuJoCoPlant(arm, arm, 0.01, [2000.0, 1500.0, 1500.0, 1500.0, 1500.0, 500.0, 500.0], reference_pose=HOME)


def test_motor_actuators_carry_the_projects_servo_torque_through_their_gear():
    names = [f"iiwa_joint_{i}" for i in range(1, 8)]
    motor = _plant(MOTOR, names)
    applied = _plant("urdf/iiwa14.urdf", names, end="iiwa_link_ee")
    assert motor.drive.kind == "motor" and applied.drive.kind == "applied"
    start = torch.tensor(HOME)[None]
    for plant in (motor, applied):
        plant.reset(start)
    for k in range(60):
        command = torch.tensor(HOME + 0.1 * np.sin(0.05 * k))[None]
        for plant in (motor, applied):
            plant.command(command)
            out = plant.advance()
    # the same arm under the same servo: torque as ctrl × gear is the applied torque
    assert np.abs(motor.joints() - applied.joints()).max() < 1e-9
    data = motor._data[0]
    assert np.allclose(data.qfrc_actuator[motor.arm.dofs], data.ctrl[motor.drive.actuators] * 100.0)
    # a motor's ctrl range bounds the torque: ±0.4 × 100 = 40 N m on joints 6 and 7
    assert motor.torque_limit.tolist() == [320.0, 320.0, 176.0, 176.0, 110.0, 40.0, 40.0]
    assert float(out["torque_fraction"][0]) < 1


def test_the_models_position_servo_holds_against_gravity_as_its_gains_say():
    plant = _plant(POSITION, MENAGERIE_NAMES)
    plant.reset(torch.tensor(HOME)[None])
    for _ in range(300):
        plant.command(torch.tensor(HOME)[None])
        out = plant.advance()
    q = plant.joints()[0]
    data = mujoco.MjData(plant.arm.model)
    data.qpos[plant.arm.qpos] = q
    mujoco.mj_forward(plant.arm.model, data)
    # at rest K (u − q) = g(q): the sag is gravity over the actuators' stiffness (0.027 rad on joint 2)
    assert np.abs((HOME - q) - data.qfrc_bias[plant.arm.dofs] / 2000.0).max() < 1e-8
    assert 0.02 < abs(HOME[1] - q[1]) < 0.03
    assert np.allclose(out["torque"][0].numpy(), np.abs(data.qfrc_bias[plant.arm.dofs]), atol=1e-6)
    assert plant.summary()["servo"] == "model"


def test_the_lead_inverts_the_models_servo_along_a_smooth_path():
    """The servo law's lead (the arm's inverse dynamics over the actuators' stiffness) keeps the model's
    slow servo on a joint path moving at up to 0.4 rad/s within 0.1 mrad (0.043 measured); the setpoint sent
    bare is more than 30 mrad off (65 measured: the lag and the sag)."""
    plant = _plant(POSITION, MENAGERIE_NAMES)
    law = plant.servo_law()

    def path(t):
        return HOME + 0.2 * (1 - np.exp(-((t / 0.5) ** 2))) * np.sin(2 * np.pi * 0.3 * t)

    worst = {}
    for lead in (True, False):
        plant.reset(torch.tensor(path(0.0))[None])
        law.reset(path(0.0)[None])
        errors = []
        for k in range(1, 300):
            wanted = path(k * 0.01)[None]
            command = law.invert(wanted) if lead else wanted
            assert np.allclose(law.reach(command), wanted) or not lead  # the inverse's forward
            plant.command(torch.tensor(command))
            plant.advance()
            law.send(command)
            errors.append(np.abs(plant.joints()[0] - wanted[0]).max())
        worst[lead] = max(errors[100:])
    assert worst[True] < 1e-4 and worst[False] > 0.03, worst


def test_the_lead_counts_the_joints_own_damping_once(tmp_path):
    """The test arm's joints have damping 0.5 N m s/rad of their own. The servo model's inverse dynamics
    already carry it (a passive force), so the lead adds only the actuators' damping: counted twice it
    missed this path by 2.4e-4 rad; once, by 3.9e-5."""
    arm, _ = _arm(_write(tmp_path, TEST_ARM), names=["a1", "a2", "a3", "a4", "a5"], end="tool_mount")
    assert arm.model.dof_damping[arm.dofs].tolist() == [0.5] * 5
    home = np.array([0.0, 0.4, 0.0, -0.8, 0.0])
    plant = MuJoCoPlant(arm, arm, 0.01, [500.0] * 5, torque_limit=[200.0] * 5, reference_pose=home)
    law = plant.servo_law()

    def path(t):
        return home + 0.2 * (1 - np.exp(-((t / 0.5) ** 2))) * np.sin(2 * np.pi * 0.3 * t)

    plant.reset(torch.tensor(path(0.0))[None])
    law.reset(path(0.0)[None])
    errors = []
    for k in range(1, 300):
        command = law.invert(path(k * 0.01)[None])
        plant.command(torch.tensor(command))
        plant.advance()
        law.send(command)
        errors.append(np.abs(plant.joints()[0] - path(k * 0.01)).max())
    assert max(errors[100:]) < 1e-4


# --- the app: one file for the kinematics and the plant ----------------------------------------------


def _cfg(*overrides):
    return make_config(["logging.tensorboard=false", "logging.figures=false", "kinematics.backend=fused", *overrides])


def _run(tmp_path, *overrides):
    from baornn_torch.app import run

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return run(_cfg(*overrides), output_dir=tmp_path)


@pytest.mark.slow
def test_a_menagerie_style_iiwa_runs_as_kinematics_and_plant_under_its_own_servo(tmp_path):
    metrics = _run(tmp_path, "robot=iiwa14_mjcf", "plant=mujoco", "controller=baornn_plus", "steps=200")
    assert metrics["servo"] == "model" and metrics["feedback"] == "invert"
    assert metrics["incision_violation_steps"] == 0 and metrics["command_clamped_steps"] == 0
    assert metrics["tracking_max_mm"] < 0.1 and metrics["rcm_max_mm"] < 0.1, metrics["tracking_max_mm"]
    assert not metrics["partial"]


@pytest.mark.slow
def test_a_plant_that_does_not_follow_stops_the_run_and_keeps_its_results(tmp_path):
    drop = "plant.faults=[{kind:torque_drop,joint:2,fraction:0.05,at:1.0,duration:100}]"
    common = ["plant=mujoco", "controller=rcm_jacobian", "steps=300", "feasibility.check=off", drop]
    with pytest.raises(
        RunInterrupted, match=r"safety stop at control step 1\d\d: trial 0: the tool's line is [\d.]+ mm from the port"
    ) as caught:
        _run(tmp_path / "stop", *common)
    assert "\n" not in str(caught.value)
    metrics = json.loads((tmp_path / "stop" / "metrics.json").read_text())
    assert metrics["partial"] and 100 < metrics["steps_done"] < 150 and "safety stop" in metrics["error"]
    assert (tmp_path / "stop" / "rollout.npz").is_file()
    # warn: flagged, and run to the end
    metrics = _run(tmp_path / "warn", *common, "safety.on_divergence=warn")
    assert not metrics["partial"] and metrics["incision_violation_steps"] > 100


def test_the_divergence_line_names_the_joint_since_when_and_by_how_much():
    from baornn_torch.rollout.safety import DivergenceGuard, SafetyMonitor

    guard = DivergenceGuard(SafetyMonitor(0.005, divergence_rad=0.1, divergence_periods=3))
    error = torch.zeros(2, 7, dtype=torch.float64)
    for k in range(10, 14):
        error[1, 4] = 0.1 + 0.01 * k
        diverged = guard.update(error)
    assert diverged.tolist() == [False, True]
    line = guard.describe(13, 0.01, diverged, [f"j{i}" for i in range(1, 8)])
    assert (
        line
        == "trial 1: the arm does not follow its command: joint 5 (j5) is 0.23 rad from it, more than safety.divergence_rad=0.1 since step 10 (t = 0.1 s)"
    )
    with pytest.raises(ConfigError, match="safety.on_divergence must be stop or warn, got 'hold'"):
        SafetyMonitor(0.005, on_divergence="hold")


@pytest.mark.slow
def test_the_stop_is_one_line_and_exit_code_2_from_the_cli(tmp_path):
    from baornn_torch.app import main

    proc = run_console(
        main,
        "baornn",
        "plant=mujoco",
        "controller=rcm_jacobian",
        "steps=200",
        "feasibility.check=off",
        "logging.tensorboard=false",
        "logging.figures=false",
        "plant.faults=[{kind:torque_drop,joint:2,fraction:0.05,at:1.0,duration:100}]",
        f"hydra.run.dir={tmp_path}",
    )
    assert proc.returncode == 2
    errors = [line for line in proc.stderr.splitlines() if line.startswith("baornn: error:")]
    assert len(errors) == 1 and "safety stop at control step" in errors[0] and "Traceback" not in proc.stderr
    assert json.loads((tmp_path / "metrics.json").read_text())["partial"]
