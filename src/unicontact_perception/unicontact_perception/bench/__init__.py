"""Perception benches (segmentation and scene); each is a `unicontact bench` subcommand."""
