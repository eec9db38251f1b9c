"""Driver plugins of the simulation (entry-point group ``ehs_control.drivers``)."""
