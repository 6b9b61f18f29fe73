import torch
from baornn_torch import Circle, UnrolledNetwork, build_kinematics, presets

kin = build_kinematics("urdf/iiwa14.urdf", tool_length=0.30)           # iiwa 14 + a 0.30 m tool
rcm = torch.tensor([0.55, 0.0, 0.35], dtype=torch.float64)                # the incision point P_rcm
cell = presets.paper(kin, rcm, rcm_weight=2.5, seed=0)                     # the paper's cell, Λ = 2.5
net = UnrolledNetwork(cell, iterations_per_step=30)                       # K iterations per control step
home = torch.tensor([[0.0, 0.5, 0.0, -1.2, 0.0, 0.9, 0.0]], dtype=torch.float64).repeat(4, 1)  # 4 trials
path = Circle(radius=0.03)                                                # eq. 27, relative to P_rcm
out = net(home, path.reference(rcm, steps=1000), start_reference=path.start(rcm))
print(f"tracking RMS {out.tracking_error.square().mean().sqrt() * 1e3:.2f} mm, d_perp max {out.d_perp.max() * 1e3:.2f} mm")
