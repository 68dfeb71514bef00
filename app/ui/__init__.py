"""The console: HTML pages at ``/ui`` that read the REST API from the browser."""
