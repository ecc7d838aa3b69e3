"""Cloth: CloSim (the learned cloth module)."""
