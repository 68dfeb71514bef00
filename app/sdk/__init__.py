"""The client side: the HTTP client, RecordEdges and the worker; they
talk to the service over HTTP."""
