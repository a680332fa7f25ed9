"""The Wall-OSS-0.5 network: MoT decoder (VL expert + Action expert), flow matching, HF loading."""

from policy.model.hf_loading import LoadReport
from policy.model.wall_oss import WallOSS

__all__ = ["LoadReport", "WallOSS"]
