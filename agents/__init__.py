"""The robot process and its vehicle adapters (Zenoh runner, simulator and MAVLink vehicles)."""
