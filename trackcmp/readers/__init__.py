"""Readers of recordings and label files, one module per format."""
