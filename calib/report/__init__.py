"""Pictures and pages of a calibration: matplotlib figures and the self-contained HTML report."""
