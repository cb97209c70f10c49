"""Motion-capture output of the simulator: the world's true poses as a tracker would stream them."""

from sim_hal.mocap.natnet import MocapBody, NatNetStreamer, parse_mocap_url

__all__ = ["MocapBody", "NatNetStreamer", "parse_mocap_url"]
