"""Deployment: the actor exported alone (export.py) and the whole onboard step as one artefact (step.py)."""
