"""Render-and-compare pose fitting, SE(3) helpers and depth calibration."""
