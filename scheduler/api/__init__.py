"""The engine's control API on FastAPI and uvicorn: the server side only.

:mod:`scheduler.engine.control` owns the contract (the target protocols, the limits,
the client, and :class:`~scheduler.engine.control.ControlServer`, which imports this
package when a server starts): the command line never imports FastAPI.

- :mod:`.guard`: the checks of a request's head (token, length), pure, shared by the
  connection gate and the application;
- :mod:`.gate`: the uvicorn protocol that bounds each connection (time, size, count);
- :mod:`.share`: one status build shared by every request while it is fresh;
- :mod:`.models`: the pydantic bodies and answers (the OpenAPI document);
- :mod:`.app`: the FastAPI application;
- :mod:`.server`: uvicorn on its own thread.
"""
