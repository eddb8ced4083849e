"""Seeing the swarm: the rerun logger, its Zenoh subscriber (``realm viz``) and the default blueprint."""
