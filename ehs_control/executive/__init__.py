"""The in-process real-time executive: a driver plugin and a law in one loop, one process.

ros2_control's controller manager in Python: the hardware interface
(:class:`ehs_control.driver.interface.ActuatorDriver`) is loaded into the controller's process
and one thread runs read -> law -> write every period with no middleware call inside it
(:mod:`ehs_control.executive.loop`); each period's row goes into a preallocated ring
(:mod:`ehs_control.executive.ring`) that non-real-time threads publish on the contract topics and
record to MCAP from (:mod:`ehs_control.executive.node`).
"""
