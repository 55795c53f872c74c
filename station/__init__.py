"""station: the controller — state machine, recipes, journal, CLI and operator console."""
