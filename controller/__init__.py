"""Pure-Python controllers, the Rig interface, the PC-side estimator and the control loop.

Nothing here imports MuJoCo or pyserial: the same code drives the twin and the real rig.
"""
