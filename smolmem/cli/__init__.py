"""The `smolmem` console command (LeRobot-style subcommands)."""
