"""The HTTP services: three model services (policy, world model, reward) and the search service."""
