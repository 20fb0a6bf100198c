"""Viewing the twin and a rig: meshcat in a browser, the scope, and plots."""
