"""The thin HTTP layer: parse, call the store or a service, shape the response."""
