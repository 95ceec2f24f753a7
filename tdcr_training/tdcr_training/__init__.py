"""Bag recording, data campaign, dynamics and policy learning, export and evaluation for the TDCR."""
