"""Thin FastAPI routers: parse, call one :class:`web.runtime.Runtime` method, shape the answer."""
