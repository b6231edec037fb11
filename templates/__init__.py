"""Parametric holder and closure templates (build123d parts), installed as
``splintcad.templates``."""
