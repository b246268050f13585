"""``amber console``: the operator web console (Starlette + uvicorn), a Zenoh client like any other."""
