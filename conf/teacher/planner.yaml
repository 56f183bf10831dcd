# The default recipe (glider_torchrl/rl/trainer.py): the classical planner flies onboard, and MADDPG trains a
# bounded correction of its action (rl/models.py:PlannerResidual). Every value is the schema's
# (glider_torchrl/rl/config.py:TeacherConfig and the schema's other parts): `python train.py` trains with them.
defaults:
  - teacher_schema
