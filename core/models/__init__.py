"""The generators' networks, their pose encoding and the generator interface."""
