"""Hardware driver node, board protocol codec and board emulator."""
