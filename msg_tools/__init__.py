"""The bottom layer, shared by sim_bridge and apc_controller: the exception tree (`errors`), the
data paths (`paths`), ROS message <-> numpy conversions (in pairs), bags and the recorder.

Imports nothing itself: importing `msg_tools.errors` from the ROS-free core loads no ROS.
"""
