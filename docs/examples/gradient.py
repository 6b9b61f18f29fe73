import torch
from baornn_torch import Circle, UnrolledNetwork, build_kinematics, presets
from baornn_torch.planning.port_gradient import joint_cost

kin = build_kinematics("urdf/iiwa14.urdf", tool_length=0.30, backend="fused")
rcm = torch.tensor([0.55, 0.0, 0.35], dtype=torch.float64)
home = torch.tensor([[0.0, 0.5, 0.0, -1.2, 0.0, 0.9, 0.0]], dtype=torch.float64)
path = Circle(radius=0.03)
net = UnrolledNetwork(presets.baornn_plus(kin, rcm, seed=0), iterations_per_step=10)  # backward="implicit"
offset = torch.zeros(3, dtype=torch.float64, requires_grad=True)  # shifts the whole path
out = net(home, path.reference(rcm, 200) + offset, start_reference=path.start(rcm) + offset, lead_in=path.lead_in(rcm, 200, 50) + offset)
cost = joint_cost(out.theta, kin.lower, kin.upper, motion_weight=10.0).sum()  # limit barrier + joint motion
cost.backward()  # one 5 x 5 solve per step: no graph of the 2000 iterations was kept
print(f"steps solved {100 * net.converged.double().mean():.0f} %, cost {cost:.3f}, gradient {[round(g, 2) for g in offset.grad.tolist()]} per m")
