"""The one generation pipeline and its steps: sampling, rhythm, style, whole body."""
