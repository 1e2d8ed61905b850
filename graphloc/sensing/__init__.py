"""Sensing: the simulated sonar sweep, feature extraction and classification, sensor
faults, whole simulated runs."""
