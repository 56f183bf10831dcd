# @package _global_
# The classical planner as teacher (glider_torchrl/rl/teacher.py): DAgger rounds on the actors' own states,
# then (episodes > 0) MADDPG with a Q-filtered cloning term. The teacher's values are the schema's
# (rl/config.py:TeacherConfig); what it changes elsewhere, each with its reason (docs/results.md):
defaults:
  - /teacher/teacher_schema@teacher
env:
  conflict_map: true  # the actors read the planner's conflict map: its avoidance is learnable from it
algo:
  actor_hidden: 256  # the clone needs the width: 3 x 256, 0.27-0.30 km alone after 4 rounds; 2 x 64, 0.51-0.57
  actor_depth: 3
episodes: 0  # the clone alone: every MADDPG fine-tuning measured undid it (0.28 km alone -> 0.44-18 km)
