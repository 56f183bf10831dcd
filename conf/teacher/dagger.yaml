# The classical planner teaches the actors by DAgger (rl/teacher.py) before the MADDPG stage; its values are the
# schema's (rl/config.py:TeacherConfig). The recipe around it, with the actors' size and the residual's bound,
# is the preset experiment=two_stage.
defaults:
  - teacher_schema
  - _self_
name: dagger
