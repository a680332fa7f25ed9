"""The live robot loop: what runs while a browser drives the robot, without any GUI.

The control thread (:class:`SimLoop`) ticks the env; the operator lock and connected browsers
(:mod:`~app.live.session`) say who may drive; the :class:`TeleopCommand` is the target it drives to;
each tick is published as a :class:`TickSnapshot` through a :class:`Latest` mailbox to the scene
mirror (:class:`SceneMirror`, MuJoCo into viser) and the camera streaming thread
(:class:`CameraFeed`, rendering on its own :class:`~app.live.render_twin.RenderTwin`); background
threads and the save's render processes lower their priority (:mod:`~app.live.priority`) so the
control loop wins the CPU.
"""

from app.live.camera_feed import CameraFeed
from app.live.latest import Latest
from app.live.priority import SAVE_NICE, favour_interactive_threads
from app.live.render_twin import EnvSpec, make_env
from app.live.scene_mirror import SceneMirror
from app.live.session import ClientRegistry, OperatorLock
from app.live.sim_loop import RateMeter, SimLoop
from app.live.snapshot import TickSnapshot
from app.live.teleop import TeleopCommand, TeleopLimits, hold_target, mat_to_quat, quat_to_mat

__all__ = [
    "SAVE_NICE",
    "CameraFeed",
    "ClientRegistry",
    "EnvSpec",
    "Latest",
    "OperatorLock",
    "RateMeter",
    "SceneMirror",
    "SimLoop",
    "TeleopCommand",
    "TeleopLimits",
    "TickSnapshot",
    "favour_interactive_threads",
    "hold_target",
    "make_env",
    "mat_to_quat",
    "quat_to_mat",
]
