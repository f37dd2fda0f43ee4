"""Calibration: the search on one capture and the choice of order, joint and multi-sweep calibration,
calibration files, lab workflows and batches."""
