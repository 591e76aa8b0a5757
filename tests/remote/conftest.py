"""One S3 API on loopback for the whole test session: moto's server on 127.0.0.1 at a free port,
dummy credentials, one bucket. Nothing here reaches a real AWS endpoint."""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass

import pytest

BUCKET = "ghost-test"
_ENV = {"AWS_ACCESS_KEY_ID": "testing", "AWS_SECRET_ACCESS_KEY": "testing", "AWS_SESSION_TOKEN": "testing",
        "AWS_DEFAULT_REGION": "us-east-1", "AWS_CONFIG_FILE": os.devnull, "AWS_SHARED_CREDENTIALS_FILE": os.devnull}


@dataclass
class S3Server:
    """The running server; :meth:`stop` closes its socket (a fault), :meth:`start` brings it back
    on the same port with its objects (moto keeps them in this process)."""

    host: str
    port: int
    server: object
    running: bool = True

    @property
    def endpoint(self) -> str:
        return f"http://{self.host}:{self.port}"

    def stop(self) -> None:
        self.server.stop()  # type: ignore[attr-defined]
        self.server._server.server_close()  # type: ignore[attr-defined]  # refuse, rather than hang, new connections
        self.running = False

    def start(self) -> None:
        from moto.server import ThreadedMotoServer

        if self.running:
            return
        self.running = True
        self.server = ThreadedMotoServer(ip_address=self.host, port=self.port, verbose=False)
        self.server.start()


@pytest.fixture(scope="session")
def s3(tmp_path_factory: pytest.TempPathFactory) -> Iterator[S3Server]:
    pytest.importorskip("moto.server")
    import boto3
    import fsspec.config
    from moto.server import ThreadedMotoServer

    saved = {k: os.environ.get(k) for k in [*_ENV, "AWS_ENDPOINT_URL", "GHOST_CACHE"]}
    os.environ.update(_ENV)
    server = ThreadedMotoServer(ip_address="127.0.0.1", port=0, verbose=False)
    server.start()
    host, port = server.get_host_and_port()
    srv = S3Server(host, port, server)
    os.environ["AWS_ENDPOINT_URL"] = srv.endpoint
    os.environ["GHOST_CACHE"] = str(tmp_path_factory.mktemp("ghost-cache"))
    boto3.client("s3", endpoint_url=srv.endpoint).create_bucket(Bucket=BUCKET)
    # fsspec's config, where a user sets S3 options too: a stopped server fails fast
    saved_conf = fsspec.config.conf.get("s3")
    fsspec.config.conf["s3"] = {"config_kwargs": {"retries": {"max_attempts": 1}, "connect_timeout": 2}}
    try:
        yield srv
    finally:
        if saved_conf is None:
            fsspec.config.conf.pop("s3", None)
        else:
            fsspec.config.conf["s3"] = saved_conf
        srv.server.stop()  # type: ignore[attr-defined]
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


@pytest.fixture
def bucket_url(s3: S3Server, request: pytest.FixtureRequest) -> str:
    """A prefix of its own for each test."""
    return f"s3://{BUCKET}/{request.node.name.replace('[', '-').replace(']', '')}"


@dataclass
class ServerLog:
    """What the S3 server was asked while the block ran, from its own request log (werkzeug's
    access lines): ``(method, path, query)`` per request."""

    requests: list[tuple[str, str, str]]

    def objects(self, method: str) -> list[str]:
        """Paths of ``method`` requests on an object (a key, not a bucket listing)."""
        return [p for m, p, q in self.requests if m == method and p.strip("/").count("/") >= 1]

    def listings(self) -> list[str]:
        return [q for m, p, q in self.requests if m == "GET" and p.strip("/").count("/") == 0 and "list-type" in q]


@pytest.fixture
def server_log(s3: S3Server) -> Iterator[ServerLog]:
    import logging
    import re

    # (a 206 line is coloured: escape codes stand between the quote and the method)
    line = re.compile(r'(?<![A-Z])(GET|HEAD|PUT|POST|DELETE) (/[^ ?"]*)\??([^ "]*) HTTP')
    log = ServerLog([])

    class Handler(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            m = line.search(record.getMessage())
            if m:
                log.requests.append((m.group(1), m.group(2), m.group(3)))

    logger = logging.getLogger("werkzeug")
    handler, level = Handler(), logger.level
    logger.addHandler(handler)
    logger.setLevel(logging.INFO)
    try:
        yield log
    finally:
        logger.removeHandler(handler)
        logger.setLevel(level)


@pytest.fixture
def bytes_read() -> Iterator[list[int]]:
    """Sizes of the object bodies s3fs received (each ranged or whole GET), one entry a request.
    s3fs binds its sync methods when an instance is made, so fsspec's cached instances are
    dropped on the way in and out."""
    import s3fs

    got: list[int] = []
    cat = s3fs.S3FileSystem._cat_file

    async def counted(self: s3fs.S3FileSystem, path: str, *args: object, **kw: object) -> bytes:
        data = await cat(self, path, *args, **kw)
        got.append(len(data))
        return data

    s3fs.S3FileSystem._cat_file = counted  # type: ignore[method-assign]
    s3fs.S3FileSystem.clear_instance_cache()
    try:
        yield got
    finally:
        s3fs.S3FileSystem._cat_file = cat  # type: ignore[method-assign]
        s3fs.S3FileSystem.clear_instance_cache()
