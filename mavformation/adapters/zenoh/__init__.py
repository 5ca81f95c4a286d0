"""The agent's Zenoh adapter: bus, payload, configs, secured mode."""
