"""The simulated ODIN vehicle with its arm: plant, backend, HIL server and CAN hub."""
