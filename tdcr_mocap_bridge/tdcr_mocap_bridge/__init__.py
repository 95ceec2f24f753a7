"""Mocap bridge: 120 Hz motion-capture poses in, one tip pose per 50 Hz control tick out, in tdcr_base."""
