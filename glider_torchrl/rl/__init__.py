"""Learning: MADDPG's models, the loss composition and the trainer loop, with its logging, progress file,
best-actor selection and checkpoints."""
