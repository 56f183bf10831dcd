# No teacher: MADDPG on the actors' own weights. The recipe from scratch is the preset experiment=scratch.
defaults:
  - teacher_schema
  - _self_
name: none
