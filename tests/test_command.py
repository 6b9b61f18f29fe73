"""The command path to the servo (issue 20): the joint and velocity clamp, the compensation's anti-windup, the
safety monitor on the command sent and the divergence guard, alone and in closed loops on arms the
controller's model does not describe (other inertias, a hard stop, pybullet_data's iiwa)."""

import math
import warnings

import mujoco
import numpy as np
import pytest
import torch

from baornn_torch import Circle, UnrolledNetwork
from baornn_torch.errors import ConfigError, RunInterrupted
from baornn_torch.kinematics import PROJECT_ROOT
from baornn_torch.plant import CommandLimits, CommandPath, ServoCompensation, make_plant
from baornn_torch.presets import baornn_plus
from baornn_torch.rollout import SafetyMonitor
from baornn_torch.rollout.safety import CLAMPED, COMMAND_INCISION, DIVERGED, HELD, DivergenceGuard

from .conftest import RCM_POINT, READY, f64, make_config

RCM = f64(*RCM_POINT)
HOME = f64(*READY)[None]
INF = torch.full((2,), math.inf, dtype=torch.float64)


def box(lower=(-1.0, -2.0), upper=(1.0, 2.0), reach=(0.1, 0.2)):
    return CommandLimits(f64(*lower), f64(*upper), None if reach is None else f64(*reach))


# --- the clamp ---------------------------------------------------------------------------------------


def test_the_clamp_keeps_each_joint_in_its_limits_and_its_velocity_box():
    limits = box()
    previous = f64(0.95, 0.0)[None]
    sent, clamped = limits.clamp(f64(1.5, -0.05)[None], previous)
    # joint 1: the limit 1.0 binds before the velocity box 0.95 + 0.1; joint 2 moves 0.05 < 0.2 freely
    assert sent.tolist() == [[1.0, -0.05]] and clamped.tolist() == [[True, False]]
    sent, clamped = limits.clamp(f64(0.5, 1.0)[None], previous)
    # joint 1 may move 0.1 per period (to 0.85), joint 2 0.2 (to 0.2)
    assert torch.allclose(sent, f64(0.85, 0.2)[None], atol=1e-15) and clamped.all()
    # a previous command outside the box (a start pose within the margin) still yields a command in the limits
    sent, _ = limits.clamp(f64(1.5, 0.0)[None], f64(1.3, 0.0)[None])
    assert float(sent[0, 0]) <= 1.0


def test_a_command_the_fault_reaction_replaces_stays_in_the_limits():
    limits = box()
    path = CommandPath(limits)
    path.reset(f64(0.0, 0.0)[None])
    command = path(f64(0.05, 0.0)[None], f64(0.0, 0.0)[None])
    # a locked joint's measured angle, noise and all, just past the limit less the margin
    replaced = path.replace(command, f64(1.0 + 1e-6, -0.05)[None])
    assert replaced.sent.tolist() == [[1.0, -0.05]] and torch.equal(path._sent[-1], replaced.sent)


def test_the_limits_of_an_arm_take_the_margin_and_the_period(iiwa):
    limits = CommandLimits.of(iiwa, 0.01, margin=0.005)
    assert torch.allclose(limits.lower, iiwa.lower + 0.005) and torch.allclose(limits.upper, iiwa.upper - 0.005)
    assert torch.allclose(limits.reach, iiwa.velocity_limit * 0.01)
    assert CommandLimits.of(iiwa, None).reach is None
    with pytest.raises(ConfigError, match=r"plant.command_margin must be >= 0 rad and below half the narrowest joint range"):
        CommandLimits.of(iiwa, 0.01, margin=-0.001)


# --- anti-windup ------------------------------------------------------------------------------------


def blocked_joint(compensation, limits, steps=60, stuck=0.9):
    """Joint 1 is held at ``stuck`` (a hard stop the controller does not know) while the controller's pose
    sits at 0.95: the measured error never closes. → the commands sent (steps, 2)."""
    path = CommandPath(limits, compensation)
    pose = f64(0.95, 0.3)[None]
    path.reset(pose)
    sent = []
    for _ in range(steps):
        measured = torch.minimum(path._sent[-1], f64(stuck, math.inf))  # joint 2 follows exactly
        sent.append(path(pose, measured).sent[0])
    return torch.stack(sent), path


def test_a_compensation_for_held_commands_learns_at_most_half_a_step_and_leads_no_drift():
    """For a command held over several of the arm's periods the level's gain is capped at 1/2 and the drift
    lead is off (a level that adopts the hold's transient in full, or a lead over a few commands, rang);
    a slower level keeps its gain, and the compensation it came from is unchanged."""
    fast = ServoCompensation.for_period(0.1, 0.015, 0.2, max_offset=0.05)  # γ = 1 − e^(−0.1/0.015) ≈ 0.9987
    held = fast.held()
    assert held.gain == 0.5 and held.window == 0 and held.max_offset == 0.05 and held.anti_windup
    assert fast.gain == pytest.approx(1 - math.exp(-0.1 / 0.015)) and fast.window == 2
    slow = ServoCompensation.for_period(0.01, 0.1, 0.2).held()
    assert slow.gain == pytest.approx(1 - math.exp(-0.1)) and slow.window == 0
    held.reset(torch.zeros(1, 2, dtype=torch.float64))
    error = torch.tensor([[0.02, -0.01]], dtype=torch.float64)
    assert torch.allclose(held.offset(error), 0.5 * error)  # half the error at the first command, no lead
    fast.reset(torch.zeros(1, 2, dtype=torch.float64))
    fast.offset(error)  # what the original learnt is not the held one's, nor the other way
    fresh = fast.held()
    assert fresh.largest_offset == 0.0 < fast.largest_offset
    fresh.reset(torch.zeros(1, 2, dtype=torch.float64))
    assert torch.allclose(fresh.offset(error), 0.5 * error) and torch.allclose(held.offset(error), 0.75 * error)
    assert ServoCompensation(0.8, anti_windup=False).held().max_offset == math.inf  # unbounded stays unbounded


def test_a_blocked_joint_winds_the_old_compensation_past_its_limit_and_not_the_new():
    free = CommandLimits(-INF, INF, None)
    old, _ = blocked_joint(ServoCompensation(gain=0.5, anti_windup=False), free)
    # the level integrates the 0.05 rad the stop withholds: 0.95 + 0.05·k after k steps, past the 1.0 limit
    assert float(old[:, 0].max()) > 1.0 + 1.0
    assert torch.allclose(old[:, 1], f64(0.3).expand(60))  # joint 2, which follows, gets no offset
    new, path = blocked_joint(ServoCompensation(gain=0.5), box(reach=None))
    assert float(new[:, 0].max()) <= 1.0  # never past the limit
    assert path.clamped_steps > 0 and path.largest_offset <= 0.1 + 1e-15
    # once clamped, the level is frozen: the command stays where the clamp put it
    first = int(torch.nonzero(new[:, 0] == 1.0)[0])
    assert torch.equal(new[first:, 0], torch.ones(60 - first, dtype=torch.float64))


def test_the_level_is_bounded_and_frozen_where_the_servo_saturates():
    compensation = ServoCompensation(gain=0.5, max_offset=0.02)
    compensation.reset(f64(0.0, 0.0)[None])
    for _ in range(20):
        offset = compensation.offset(f64(0.1, 0.004)[None])
    assert torch.allclose(offset, f64(0.02, 0.004)[None], atol=1e-9)  # bounded; an error within the bound converges to it
    frozen = torch.tensor([[False, True]])
    offset = compensation.offset(f64(0.1, -0.5)[None], frozen)
    assert torch.allclose(offset, f64(0.02, 0.004)[None], atol=1e-9)  # the saturated joint keeps its level
    with pytest.raises(ConfigError, match="plant.compensation_max_offset must be > 0 rad, got 0"):
        ServoCompensation(max_offset=0)


def test_the_divergence_guard_counts_periods_in_a_row():
    guard = DivergenceGuard(SafetyMonitor(0.005, divergence_rad=0.1, divergence_periods=3))
    errors = [0.2, 0.2, 0.05, 0.2, 0.2, 0.2, 0.2]  # trial 0; trial 1 is always within
    seen = [guard.update(f64(e, 0.0)[None].repeat(2, 1) * torch.tensor([[1.0], [0.0]], dtype=torch.float64)).tolist() for e in errors]
    assert [s[0] for s in seen] == [False, False, False, False, False, True, True]
    assert not any(s[1] for s in seen)
    with pytest.raises(ConfigError, match="safety.divergence_periods must be a whole number >= 1, got 0"):
        SafetyMonitor(0.005, divergence_periods=0)


def test_a_safety_stop_is_called_for_by_a_violation_under_stop_alone():
    """In and out of process one rule decides a stop: a violation bit set, on_violation=stop; flags that
    name no violation (a clamp, a hold) or another policy never stop a run."""
    flags = torch.tensor([0, COMMAND_INCISION], dtype=torch.int32)
    assert SafetyMonitor(0.005, "stop").stops_on(flags)
    assert not SafetyMonitor(0.005, "warn").stops_on(flags) and not SafetyMonitor(0.005, "hold").stops_on(flags)
    assert not SafetyMonitor(0.005, "stop").stops_on(torch.tensor([CLAMPED, HELD], dtype=torch.int32))
    assert not SafetyMonitor(0.005, "stop").stops_on(None)  # a step without flags: no safety to judge


# --- closed loops on arms the controller's model does not describe -----------------------------------


def heavy_iiwa_with_a_stop(tmp_path, stop: float, scale: float = 1.3):
    """The iiwa 14 with every link's mass and inertia × ``scale`` and joint 6 stopped at ``stop`` rad (its
    URDF limit, which the controller uses, is 2.09 rad; the default circle takes it to 1.78 rad)."""
    spec = mujoco.MjSpec.from_file(str(PROJECT_ROOT / "urdf/iiwa14.urdf"))
    spec.compiler.fusestatic = False
    for body in spec.bodies:
        if body.mass > 0:
            body.mass *= scale
            body.inertia = [v * scale for v in body.inertia]
            body.fullinertia = [v * scale for v in body.fullinertia]
    joint = next(j for j in spec.joints if j.name == "iiwa_joint_6")
    joint.range = [joint.range[0], stop]
    path = tmp_path / "heavy_iiwa.xml"
    path.write_text(spec.to_xml())
    return path


def closed_loop(kin, model, old=False, on_violation="warn", steps=300, on_divergence="warn"):
    """BAORNN+ on the default circle, closed around ``model`` (with 0.3 kg of tool its servo does not know)
    → (rollout, network, the warnings' texts). ``on_divergence``: warn, so that what a violation does
    under ``on_violation`` shows (stop ends the run at a divergence, whatever ``on_violation`` says)."""
    plant = make_plant(
        "mujoco",
        kinematics=kin,
        urdf="urdf/iiwa14.urdf",
        model=str(model),
        end_frame="iiwa_link_ee",
        rcm_point=RCM_POINT,
        incision_radius=0.005,
        dt=0.01,
        payload_error=0.3,
    )
    compensation = ServoCompensation.for_period(0.01, 0.015, 0.2, anti_windup=not old)
    net = UnrolledNetwork(
        baornn_plus(kin, RCM, pairs=8, seed=0),
        iterations_per_step=4,
        dt=0.01,
        plant=plant,
        compensation=compensation,
        hold_steps=100,
        safety=SafetyMonitor(0.005, on_violation, on_divergence=on_divergence),
    )
    if old:  # before issue 20: nothing clamped the command
        net.closed_loop.commands.limits = CommandLimits(kin.lower * math.inf, kin.upper * math.inf, None)
    circle = Circle()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        out = net(HOME, circle.reference(RCM, steps), circle.start(RCM), lead_in=circle.lead_in(RCM, steps, 100))
    return out, net, [str(w.message) for w in caught]


@pytest.mark.slow
def test_a_heavier_arm_against_a_stop_left_the_incision_before_and_holds_it_now(iiwa_fused, tmp_path):
    model = heavy_iiwa_with_a_stop(tmp_path, stop=1.76)  # 0.02 rad short of what the path needs
    old, _, _ = closed_loop(iiwa_fused, model, old=True)
    new, net, _ = closed_loop(iiwa_fused, model)
    assert float(old.d_perp.max()) > 0.005  # the wound-up offset took the tool out of the 5 mm incision
    assert float(new.d_perp.max()) < 0.005
    sent = new.plant["commanded"]
    assert bool(((sent >= iiwa_fused.lower) & (sent <= iiwa_fused.upper)).all())
    assert net.closed_loop.commands.largest_offset <= 0.1
    # the old offset ran the command more than 0.1 rad from where the stop held the arm: a divergence
    assert int(((old.safety_flags & DIVERGED) > 0).sum()) > 0 and int(((new.safety_flags & DIVERGED) > 0).sum()) == 0
    # neither the clamp nor the offset ever took the pose the command aims at outside the incision
    assert int(((new.safety_flags & COMMAND_INCISION) > 0).sum()) == 0


@pytest.mark.slow
def test_a_joint_that_cannot_move_is_a_divergence_and_each_reaction_says_so(iiwa_fused, tmp_path):
    model = heavy_iiwa_with_a_stop(tmp_path, stop=1.2)  # the circle takes joint 6 from 0.99 to 1.78 rad
    with pytest.raises(RunInterrupted, match=r"safety stop at control step \d+: (d_perp above|.*the arm does not follow)"):
        closed_loop(iiwa_fused, model, on_violation="stop", steps=150)
    # the default divergence reaction ends the run, whatever on_violation says, in one line of what, since when and by
    # how much: here the stop takes the tool out of the incision before the joint has been apart for 5 periods
    with pytest.raises(
        RunInterrupted,
        match=r"safety stop at control step (\d+): trial 0: the tool's line is [\d.]+ mm from the port, more than twice the 5 mm "
        r"incision radius; it left the incision at step \d+ \(t = [\d.]+ s\)",
    ):
        closed_loop(iiwa_fused, model, steps=150, on_divergence="stop")
    out, _, caught = closed_loop(iiwa_fused, model, steps=150)
    assert int(((out.safety_flags & DIVERGED) > 0).sum()) > 0
    assert any(
        "the arm does not follow its command (a joint more than 0.1 rad from it for 5 control periods) for trials [0]" in c for c in caught
    )
    held, _, caught = closed_loop(iiwa_fused, model, on_violation="hold", steps=150)
    assert int(((held.safety_flags & HELD) > 0).sum()) > 0
    assert any("does not follow its command" in c and "safety.on_violation=hold" in c for c in caught)
    for run in (out, held):
        sent = run.plant["commanded"]
        assert bool(((sent >= iiwa_fused.lower) & (sent <= iiwa_fused.upper)).all())
        assert int(((run.safety_flags & CLAMPED) > 0).sum()) > 0  # the clamp bounded the commands against the stop


# --- models nobody here wrote (pybullet_data's, a dev dependency) -----------------------------------

pybullet_data = pytest.importorskip("pybullet_data", reason="pybullet (a dev dependency) brings the third-party arm models")
THIRD_PARTY = pybullet_data.getDataPath()


def issue_20_run(tmp_path, *overrides):
    """The issue's run: pybullet_data's iiwa as robot and plant, the line, two trials, seed 6."""
    from baornn_torch.app import run

    cfg = make_config(
        [
            "plant=mujoco",
            "dt=0.01",
            "controller=rcm_jacobian",
            f"robot.urdf={THIRD_PARTY}/kuka_iiwa/model.urdf",
            "robot.end_link=lbr_iiwa_link_7",
            "scene.tip_length=0.345",
            "trajectory=line",
            "steps=500",
            "trials=2",
            "seed=6",
            "logging.tensorboard=false",
            "logging.figures=false",
            "kinematics.backend=fused",
            *overrides,
        ]
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return run(cfg, output_dir=tmp_path)


@pytest.mark.slow
@pytest.mark.parametrize("contacts", [False, True])
def test_the_issue_run_on_a_third_party_iiwa_stays_inside_the_incision(tmp_path, contacts):
    """Before issue 20 trial 1 left the incision by 45 mm: the hulls of links 5 and 7 of this model touch at
    joint 6 ≈ 1.97 rad, the servo saturated against them and the compensation wound joint 6's command up
    to 5.15 rad. Contacts are off by default now; with them on, the compensation's anti-windup holds the
    incision. The servo law's inverse (the default feedback) assumes an arm that follows its servo: against a
    contact it is not one, and the inverse's lead left 0.28 mm of d⊥ in a one-off run, so that case runs
    compensate."""
    feedback = "compensate" if contacts else "invert"
    metrics = issue_20_run(tmp_path, f"plant.contacts={str(contacts).lower()}", f"plant.feedback={feedback}")
    assert metrics["incision_violation_steps"] == 0 and max(metrics["per_trial"]["rcm_max_mm"]) < 0.1
    assert max(metrics["per_trial"]["tracking_max_mm"]) < 0.142  # within 2× the open-loop replay's 0.071 mm
    assert metrics["command_limit_violations"] == 0 and metrics["compensation_max_offset_rad"] <= 0.1
    assert (metrics["torque_saturated_physics_steps"] > 0) == contacts  # the contact is what saturates the servo
    assert metrics["safety"]["divergence_flags"] == 0


def test_a_ros_style_urdf_with_package_meshes_builds_as_a_plant():
    """pybullet_data's Franka Panda names its meshes package://meshes/…; its fingers are welded, and the
    tool sits where the project's kinematics put it (the plant's own check)."""
    from baornn_torch.kinematics import build_kinematics

    urdf = f"{THIRD_PARTY}/franka_panda/panda.urdf"
    kin = build_kinematics(urdf, end_link="panda_link8", tool_length=0.2)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # every mesh is found: no warning
        plant = make_plant(
            "mujoco",
            kinematics=kin,
            urdf=urdf,
            end_frame="panda_link8",
            rcm_point=RCM_POINT,
            incision_radius=0.005,
            dt=0.01,
            kp=[600.0] * 7,
            torque_limit=[87.0] * 4 + [12.0] * 3,
        )
    model = plant.arm.model
    assert model.njnt == 7 and plant.arm.joint_names == kin.joint_names  # the two finger joints are welded
    pose = f64(0.0, 0.0, 0.0, -1.5, 0.0, 1.5, 0.0)[None]
    plant.reset(pose)
    for _ in range(10):  # the servo holds the arm where it is told
        plant.command(pose)
        out = plant.advance()
    assert float((out["theta"] - pose).abs().max()) < 1e-6


def test_a_mesh_that_cannot_be_found_is_dropped_with_one_warning(tmp_path):
    from baornn_torch.plant.model import build_arm_model

    (tmp_path / "arm_description" / "meshes").mkdir(parents=True)
    mesh = tmp_path / "arm_description" / "meshes" / "link.obj"
    mesh.write_text("v 0 0 0\nv 0.05 0 0\nv 0 0.05 0\nv 0 0 0.05\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n")
    (tmp_path / "robot").mkdir()
    urdf = tmp_path / "robot" / "arm.urdf"
    inertial = '<inertial><mass value="1"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>'
    urdf.write_text(f"""<robot name="arm">
      <link name="base"/>
      <link name="a">{inertial}<visual><geometry><mesh filename="package://elsewhere/missing.stl"/></geometry></visual>
        <collision><geometry><mesh filename="package://arm_description/meshes/link.obj"/></geometry></collision></link>
      <link name="flange"/>
      <joint name="j1" type="revolute"><parent link="base"/><child link="a"/><axis xyz="0 0 1"/>
        <limit lower="-1" upper="1" effort="10" velocity="1"/></joint>
      <joint name="fix" type="fixed"><parent link="a"/><child link="flange"/><origin xyz="0.3 0 0"/></joint>
    </robot>""")
    with pytest.warns(UserWarning, match=r"plant model arm.urdf: 1 mesh\(es\) not found \(package://elsewhere/missing.stl\)"):
        arm = build_arm_model(urdf, ["j1"], "flange", 0.1, (1, 0, 0), 0.1, RCM_POINT, 0.005, 0.001)
    assert arm.model.nmesh == 1  # the mesh found through package:// is in the model


def test_reconcile_runs_the_servo_law_on_the_commands_the_arm_actually_had():
    """A late command: the law ran its period with it, but the arm held the one before, and took the late one
    up a period later. Reconciled, the law's state is that of a law fed what the arm had, period by period,
    and its next inverse puts the arm where the controller wants it from there."""
    import numpy as np

    from baornn_torch.plant.servo_law import ServoLaw

    m, dt = 3, 0.01
    gains = dict(kp=np.full(m, 900.0), kd=np.full(m, 60.0), ki=np.zeros(m))

    def law():
        return ServoLaw(**gains, dt=dt, substeps=10)

    limits = CommandLimits(torch.full((m,), -3.0, dtype=torch.float64), torch.full((m,), 3.0, dtype=torch.float64), None)
    path = CommandPath(limits, None, 0, law())
    start = torch.zeros(1, m, dtype=torch.float64)
    path.reset(start)
    sent = []
    for pose in (0.01, 0.02):  # the first on time; the second late: the arm held the first, then took it up
        sent.append(path(torch.full((1, m), pose, dtype=torch.float64), start).sent)  # the law's inverse of the pose
        path.commit(sent[-1])
    a, b = sent
    assert path.reconcile([a, b]) and path.reconciled_periods == 2
    c = path(torch.full((1, m), 0.03, dtype=torch.float64), start).sent
    path.commit(c)
    assert not path.reconcile([c])  # on time: nothing to change
    truth = law()
    truth.reset(start.numpy())
    for command in (a, a, b, c):
        truth.send(command.numpy())
    assert np.allclose(path.law.q, truth.q, rtol=0, atol=1e-15) and np.allclose(path.law.v, truth.v, rtol=0, atol=1e-12)
    # and not what the law believed before: a and b one period each, one period fewer
    believed = law()
    believed.reset(start.numpy())
    for command in (a, b, c):
        believed.send(command.numpy())
    assert not np.allclose(believed.q, truth.q, atol=1e-6)


def test_a_stall_is_reconciled_as_periods_held():
    """Five periods passed while the node stood still: the arm held its last command through all of them."""
    import numpy as np

    from baornn_torch.plant.servo_law import ServoLaw

    m = 2
    law = ServoLaw(np.full(m, 900.0), np.full(m, 60.0), np.zeros(m), dt=0.01, substeps=10)
    limits = CommandLimits(torch.full((m,), -3.0, dtype=torch.float64), torch.full((m,), 3.0, dtype=torch.float64), None)
    path = CommandPath(limits, None, 0, law)
    start = torch.zeros(1, m, dtype=torch.float64)
    path.reset(start)
    held = torch.full((1, m), 0.05, dtype=torch.float64)
    path.commit(path(held, start).sent)
    assert path.reconcile([held] * 5)
    reference = ServoLaw(np.full(m, 900.0), np.full(m, 60.0), np.zeros(m), dt=0.01, substeps=10)
    reference.reset(start.numpy())
    for _ in range(5):
        reference.send(held.numpy())
    assert np.array_equal(path.law.q, reference.q) and np.array_equal(path.law.v, reference.v)


def test_a_command_held_for_several_periods_is_inverted_for_the_last_of_them():
    """A node that commands every third period of a faster arm: the law at the command's period, held, runs the
    arm's periods one by one (a command interpolated over the first, as the servo takes it up, then held), and
    its inverse puts the joints where they are wanted at the end of the third. Where the node was a period late,
    the periods run again as the arm had them, and the next inverse starts from there."""
    import numpy as np

    from baornn_torch.errors import ConfigError
    from baornn_torch.plant.servo_law import LeadLaw, ServoLaw

    m = 3
    gains = (np.array([2000.0, 1500.0, 500.0]), np.array([90.0, 77.0, 45.0]), np.zeros(m))
    law = ServoLaw(*gains, dt=0.006, substeps=6).held(3)
    assert (law.dt, law.substeps, law.hold) == (0.002, 2, 3)
    arm = ServoLaw(*gains, dt=0.002, substeps=2)  # the arm: one of its periods per send
    limits = CommandLimits(torch.full((m,), -3.0, dtype=torch.float64), torch.full((m,), 3.0, dtype=torch.float64), None)
    path = CommandPath(limits, None, 0, law)
    start = torch.zeros(1, m, dtype=torch.float64)
    path.reset(start)
    arm.reset(start.numpy())
    for k, pose in enumerate((0.01, 0.025, 0.03, 0.028)):
        wanted = torch.full((1, m), pose, dtype=torch.float64)
        command = path(wanted, start).sent
        path.commit(command)
        ran = [command] * (4 if k == 1 else 3)  # the second command's successor was a period late: held 4 periods
        for period in ran:
            arm.send(period.numpy())
        if k != 1:  # on time: the arm is where it was wanted, after the third period
            assert np.allclose(arm.q, wanted.numpy(), rtol=0, atol=1e-13), (k, arm.q)
        assert path.reconcile(ran)
        assert np.allclose(path.law.q, arm.q, rtol=0, atol=1e-13) and np.allclose(path.law.v, arm.v, rtol=0, atol=1e-10)
    # one period is not three: a command inverted for one period of the arm overshoots when held for three
    once = ServoLaw(*gains, dt=0.002, substeps=2)
    once.reset(start.numpy())
    u = once.invert(np.full((1, m), 0.01))
    for _ in range(3):
        once.send(u)
    assert np.abs(once.q - 0.01).max() > 1e-3
    with pytest.raises(ConfigError, match="whole physics steps"):
        ServoLaw(*gains, dt=0.006, substeps=6).held(4)
    # a model's own position actuators: their inverse differentiates the wanted poses over one servo period
    with pytest.raises(
        ConfigError, match=r"^a command held for 2 of the arm's periods \(ros.command_every=2\) needs the project's servo law"
    ):
        LeadLaw(*gains, dt=0.006, substeps=6).held(2)


@pytest.mark.slow
@pytest.mark.parametrize("report", [True, False], ids=["modelled", "unmodelled"])
def test_a_held_period_is_modelled_as_held(tmp_path, monkeypatch, report):
    """The servo law's inverse on the MuJoCo plant, the arm held on its command for three more periods at
    one step (dt = 50 ms: a controller that stood still), reported as a free-running arm on a bus reports
    its periods: modelled as held, the law is exact again at once, and d⊥ is back under 0.01 mm the step
    after; unmodelled (the law ran one period where four passed), the next inverses are wrong and the
    tool rings off the port for steps (0.1 to 0.66 mm, measured)."""
    from baornn_torch.app import run
    from baornn_torch.plant.mujoco_plant import MuJoCoPlant

    command, advance = MuJoCoPlant.command, MuJoCoPlant.advance
    seen = {"periods": 0, "last": None}

    def stalling_command(self, theta):
        seen["last"] = theta.clone()
        command(self, theta)

    def stalling_advance(self):
        seen["periods"] += 1
        out = advance(self)
        if seen["periods"] == 250:  # past the hold and the lead-in, 50 steps into the path
            for _ in range(3):
                command(self, seen["last"])
                out = advance(self)
            if report:
                out["periods"] = [seen["last"]] * 4
        return out

    monkeypatch.setattr(MuJoCoPlant, "command", stalling_command)
    monkeypatch.setattr(MuJoCoPlant, "advance", stalling_advance)
    overrides = ["dt=0.05", "steps=200", "kinematics.compile_tick=false", "logging.tensorboard=false", "feasibility.check=off"]
    cfg = make_config(overrides, "ros_node")
    metrics = run(cfg, tmp_path)
    d_perp = np.load(tmp_path / "rollout.npz")["d_perp"][:, 0] * 1e3
    stalled = int(d_perp.argmax())
    assert 0.1 < d_perp[stalled] < 1.0  # the arm settled on its held command, which leads the servo's lag
    after = d_perp[stalled + 1 :]
    if report:
        assert after.max() < 0.01 and metrics["reconciled_periods"] == 4
    else:
        assert after[:5].max() > 0.05 and metrics["reconciled_periods"] == 0


def _arm_one_period(state, target, start, law):
    """The servo's true period (the law's own equations, run outside the command path): (q, v, ∫) → at its end."""
    from baornn_torch.plant.servo_law import advance

    q, v, integral = state
    return advance(target, start, q, v, integral, law.kp, law.kd, law.ki, law.dt, law.substeps)


@pytest.mark.parametrize("catch_up", [False, True], ids=["in_flight", "caught_up"])
def test_a_command_behind_a_late_one_is_inverted_for_the_period_it_is_taken_up_in(catch_up):
    """A late command: the arm held the previous one through the period it was meant for, and takes it up in
    the next. The command after it is inverted for the period after that, from where the late one puts
    the arm: the arm then lands on the controller's pose exactly. Told of the late command either as in
    flight when the next state came (``in_flight``) or by the states that came in while the next one was
    computed (``caught_up``). Inverted as though the arm stood at its last state, it misses by a period's
    motion."""
    from baornn_torch.plant.servo_law import ServoLaw

    m, dt = 2, 0.05
    gains = (np.full(m, 400.0), np.full(m, 40.0), np.zeros(m))
    limits = CommandLimits(torch.full((m,), -3.0, dtype=torch.float64), torch.full((m,), 3.0, dtype=torch.float64), None)
    poses = [torch.tensor([[0.01 * k, -0.02 * k]], dtype=torch.float64) for k in range(1, 4)]

    def landed(told: bool) -> np.ndarray:
        law = ServoLaw(*gains, dt=dt, substeps=25)
        path = CommandPath(limits, None, 0, law)
        start = torch.zeros(1, m, dtype=torch.float64)
        path.reset(start)
        arm = (start.numpy(), np.zeros((1, m)), np.zeros((1, m)))
        first = path(poses[0], start).sent
        path.commit(first)
        arm = _arm_one_period(arm, first.numpy(), start.numpy(), law)  # on time
        assert not path.reconcile([first])  # as the law ran it
        late = path(poses[1], torch.as_tensor(arm[0])).sent
        path.commit(late)
        arm = _arm_one_period(arm, first.numpy(), first.numpy(), law)  # the late one missed it: the first held
        if told and not catch_up:
            assert path.reconcile([first], in_flight=late)
        else:
            assert path.reconcile([first])  # what the state that closed the held period says
        measured = torch.as_tensor(arm[0])
        arm = _arm_one_period(arm, late.numpy(), first.numpy(), law)  # the late one, taken up
        if told and catch_up:  # that period closed while the next command was computed
            assert path.reconcile([late], since_measured=True)
        behind = path(poses[2], measured).sent
        path.commit(behind)
        return _arm_one_period(arm, behind.numpy(), late.numpy(), law)[0]  # taken up in the period after the late one

    assert np.allclose(landed(True), poses[2].numpy(), atol=1e-9, rtol=0)
    assert np.abs(landed(False) - poses[2].numpy()).max() > 1e-3
