"""Fitting the twin to a rig: identification from logs (twin.identify, with its parts here:
the logs it reads, the linear start, the replay residual, the least-squares problem and the
latency scan), its report and choice of structure (twin.fit_report), the intervals
(twin.intervals), and the twin's predictions against a rig (twin.compare, twin.shadow)."""
