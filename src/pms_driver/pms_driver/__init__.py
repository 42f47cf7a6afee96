"""Driver node for the PMS DC servo: simulated, serial and Comedi backends."""
