"""Sensing: the camera and the own-ship navigation the tracker is given."""
