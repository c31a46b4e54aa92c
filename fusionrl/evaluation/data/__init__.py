"""Data shipped with the actors package: the fixed evaluation start configurations."""
