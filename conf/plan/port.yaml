# Candidate ports (plan.ports=[[x,y,z],...] or a disc on the body surface), the same targets for each.
defaults:
  - plan_task_schema
mode: port
