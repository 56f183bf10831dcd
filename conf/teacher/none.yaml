# MADDPG from scratch, the recipe before the teacher: the actors (2 x 64) on their observation alone.
defaults:
  - teacher_schema
name: none
