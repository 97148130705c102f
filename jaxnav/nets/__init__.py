"""jaxnav.nets: flax.linen networks (unbatched; batch them with ``jax.vmap``).

* :class:`Encoder` -- spatio-temporal graph encoder (LSTM -> GAT/GCN/SAGE -> LSTM).
* :class:`InternalStateHead`, :class:`TrajectoryHead` -- 3-layer MLP heads.
* :func:`interactivity` (eq. 14), :func:`trajectory_loss` (eq. 15).
* :class:`Policy` (alias :class:`ActorCritic`) -- recurrent actor-critic with ``actor`` /
  ``critic`` parameter subtrees; :func:`order_by_distance`, :func:`action_distribution`;
  :func:`conflict_features` (its optional timing columns, beyond the paper).
"""

from jaxnav.sim.observation import OBS_DIM

from .encoder import (
    ENCODER_KINDS,
    POS_SCALE,
    VEL_SCALE,
    Encoder,
    TypedLSTM,
    agent_types,
    encode_sequence,
    normalised_kinematics,
    present_mask,
)
from .graph import GRAPH_IMPLS, GATLayer, GCNLayer, SAGELayer, build_graph, fully_connected_edges
from .heads import (
    DEFAULT_HORIZON,
    TRAJ_OFFSET_SCALE,
    InternalStateHead,
    TrajectoryHead,
    interactivity,
    trajectory_loss,
)
from .policy import (
    ATTENTION_ROW_FEATURES,
    INTERNAL_STATE_DIM,
    POLICY_ARCHS,
    NUM_ACTIONS,
    POLICY_ROW_FEATURES,
    ActorCritic,
    EgoAttention,
    Policy,
    action_distribution,
    attention_rows,
    distance_order,
    order_by_distance,
    policy_features,
)
from .conflict import CONFLICT_FEATURES, NUM_CONFLICT_FEATURES, conflict_features
from .lstm import lstm_cells_sequence, lstm_sequence
from .tiles import DEFAULT_TILE, time_tiled

__all__ = [
    "ENCODER_KINDS", "OBS_DIM", "POS_SCALE", "VEL_SCALE", "Encoder", "TypedLSTM", "encode_sequence",
    "agent_types", "normalised_kinematics", "present_mask",
    "GRAPH_IMPLS", "GATLayer", "GCNLayer", "SAGELayer", "build_graph", "fully_connected_edges",
    "DEFAULT_HORIZON", "TRAJ_OFFSET_SCALE", "InternalStateHead", "TrajectoryHead",
    "interactivity", "trajectory_loss",
    "INTERNAL_STATE_DIM", "NUM_ACTIONS", "POLICY_ROW_FEATURES", "ActorCritic", "Policy",
    "action_distribution", "distance_order", "order_by_distance", "policy_features",
    "ATTENTION_ROW_FEATURES", "POLICY_ARCHS", "EgoAttention", "attention_rows", "lstm_sequence", "lstm_cells_sequence",
    "DEFAULT_TILE", "time_tiled", "CONFLICT_FEATURES", "NUM_CONFLICT_FEATURES", "conflict_features",
]
