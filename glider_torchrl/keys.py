"""Every TensorDict key the project writes or reads, in one table. Nothing here imports the rest of the package:
each module takes its keys from here, so a key has one spelling and one home."""

from __future__ import annotations

AGENTS = "agents"

# written by the env (env/cluster.py), [B, N, ...]
OBS = (AGENTS, "observation")  # each aircraft's own onboard observation
DATALINK = (AGENTS, "datalink")  # every other aircraft's track and intent, as received
NEIGHBOR_INDEX = (AGENTS, "neighbor_index")  # which aircraft fill the observation's neighbour slots (critics)
MISSION = (AGENTS, "mission")  # the cluster's broadcast state and target set
ACTION = (AGENTS, "action")  # normalised yaw acceleration in [-1, 1]
REWARD = (AGENTS, "reward")
DONE = (AGENTS, "done")
TERMINATED = (AGENTS, "terminated")
INFO = (AGENTS, "info")  # reward terms and episode metrics, for logging
INFO_KEYS = (
    "r_d",
    "r_u",
    "r_f",
    "r_a",
    "distance_km",
    "path_error_km",
    "min_separation_km",
    "collisions",
    "collided",
    "out_of_area",
    "lost",
)

# written by the onboard transforms (env.decoded, guidance, onboard, mission)
OWN = (AGENTS, "own")  # env.Decode: the aircraft's own state, decoded once per step
LINK = (AGENTS, "link")  # env.Decode: its neighbours as the datalink gives them
SEEN = (AGENTS, "seen")  # env.Decode: its neighbours as its observation's slots give them
MAP = (AGENTS, "conflict_map")  # guidance.ConflictMap: the planner's regret of each plan
SWITCH_ACTIVE = (AGENTS, "switch_active")  # onboard.PlannerSwitch flew this decision
LATCH = (AGENTS, "switched")  # onboard.PlannerSwitch has flown this aircraft since its cluster's reset
FENCE = (AGENTS, "geofence_override")  # onboard.Geofence changed this aircraft's action
SEPARATED = (AGENTS, "separation_override")  # onboard.Separation changed this aircraft's action
R_OVERRIDE = INFO + ("r_override",)  # onboard.OverrideCost's penalty term
RETARGETED = (AGENTS, "retargeted")  # mission.TargetAllocation changed this aircraft's target

# written by training (rl/)
TEACHER = (AGENTS, "teacher_action")  # the planner's label of a visited state (DAgger)
OBS_ACTION = (AGENTS, "obs_action")  # a critic's input
LOCAL_INPUT = (AGENTS, "local_obs_action")  # the local stream's input (critic_scope=cluster_local)
Q_VALUE = (AGENTS, "state_action_value")
REPLAYED_ACTION = (AGENTS, "replayed_action")  # the action stored in the buffer, beside the actor's own
MC_RETURN = (AGENTS, "mc_return")  # the discounted return the episode flown gave from a transition on
