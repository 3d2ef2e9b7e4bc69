"""Controller plug-in API and built-in controllers."""
