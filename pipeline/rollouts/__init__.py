"""Exploration rollouts recorded as LeRobot v3 datasets, one per split.

``policies`` picks the states an episode visits, ``writer`` renders and records them,
``reader`` opens and checks a recorded split, ``mcap_export`` writes an episode for Foxglove.
"""
