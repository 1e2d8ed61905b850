"""Outputs: the Rerun recording and viewer, the run folder, trajectories, reports and figures."""
