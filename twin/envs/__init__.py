"""The twin as environments for learning: dm_control, Gymnasium, and a vector environment on
SimBatch, and the real-time environment over any Rig."""
