"""Message helpers, MCAP recording, summer/recorder nodes and the flexarm CLI."""
