"""LaneGCN (Liang et al., ECCV 2020): map-based teacher and mapless student."""

from fokd_pyg.nn.lanegcn.loss import LaneGCNLoss, lanegcn_loss
from fokd_pyg.nn.lanegcn.model import LaneGCN
from fokd_pyg.nn.lanegcn.official import load_official_state_dict

__all__ = ["LaneGCN", "LaneGCNLoss", "lanegcn_loss", "load_official_state_dict"]
