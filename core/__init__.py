"""Contracts shared by every stage: the class table, file formats and safe writes."""
