"""Fitting the twin to a rig: identification from logs (twin.fitting.identify, with its parts here:
the logs it reads, the linear start, the replay residual, the least-squares problem and the latency
scan), its report and choice of structure (twin.fitting.fit_report), the intervals
(twin.fitting.intervals), and the twin's predictions against a rig (twin.fitting.compare,
twin.fitting.shadow)."""
