"""Figures, overlays and gait analysis of a tracking run."""
