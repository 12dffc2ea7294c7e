"""The ``/v1`` routes, a module per resource."""
