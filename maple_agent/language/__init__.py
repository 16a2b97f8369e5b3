"""The bottom layer of words."""
