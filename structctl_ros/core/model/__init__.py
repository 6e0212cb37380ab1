"""Structural models: construction, reduction and analysis of M, C, K (Meirovitch ch. 2-9)."""
