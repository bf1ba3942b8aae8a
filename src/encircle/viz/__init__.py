"""Figures (the paper's Figs. 3, 4, 7, 8) and animations."""
