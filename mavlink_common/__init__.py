"""What both sides of a MAVLink link share: connection URLs, byte links, framing."""
