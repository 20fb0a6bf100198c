"""The MuJoCo twin of the rig: model builder, SimRig, scenarios, viewer."""
