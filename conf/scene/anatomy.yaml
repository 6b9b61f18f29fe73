# The default port in a scene with things to keep clear of (issue 21). Outside the body the arm's
# self-motion (the elbow's swing, the wrist's roll about the tool) is what avoids them:
# * the patient's body: a 30 cm torso (a capsule along the table, its top surface at the port; the tool
#   exempt). Not a half-space through the port: the arm's base stands below the port's height here, so an
#   unbounded plane would hold the base and shoulder inside it;
# * a second instrument's shaft, 10 mm across, rising out of a second port 15 cm beside the first, tilted
#   towards the arm's forearm (link 5): rcm_jacobian, which does not see it, enters it by 3.6 mm on 90 steps of
#   the default circle. Following the circle exactly can keep it 1.4 mm beyond its 3 mm margin at best
#   (scripts/zone_slack.py, 2026-12-16): 1.5 cm nearer, as the scene first had it, no exact pose clears it
#   (10 mm inside at best, steps 650–800), and every controller had to give up tracking there;
# * an endoscope holder (or a lamp) overhead, a 16 cm sphere just above where the elbow goes (entered by
#   18 mm on the default circle by an arm that does not avoid it: scene.keep_out_mode=measure).
defaults:
  - scene_schema
name: anatomy
rcm_point: [0.55, 0.0, 0.35]
tip_length: 0.30
incision_radius: 0.005
tool_radius: 0.004
home: null
keep_out_weight: 100.0
keep_out:
  - {kind: capsule, name: body, start: [0.55, -0.50, 0.20], end: [0.55, 0.70, 0.20], radius: 0.15, include_tool: false, margin: 0.01}
  - {kind: capsule, name: second instrument, start: [0.55, 0.150, 0.35], end: [0.55, 0.180, 0.80], radius: 0.005, margin: 0.003}
  - {kind: sphere, name: endoscope holder, center: [0.165, 0.049, 0.873], radius: 0.08, margin: 0.005}
