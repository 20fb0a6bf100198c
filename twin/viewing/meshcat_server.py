"""meshcat's server, bound to 127.0.0.1 only, and an in-process recorder that needs no server.

meshcat's own ``meshcat-server`` binds its ZeroMQ socket to 127.0.0.1 but serves the web page on
every interface (0.0.0.0 and [::]), which exposes the rig's view to the whole network. This module
runs the same server (meshcat's ``ZMQWebSocketBridge``) with its web page on loopback only. Run as
``python -m twin.viewing.meshcat_server``; it prints ``zmq_url=...`` and ``web_url=...`` as
meshcat's server does.

:class:`RecordingWindow` keeps a scene in-process with meshcat's own scene tree and HTML export,
so writing an HTML recording starts no server and opens no socket.
"""

from __future__ import annotations

import atexit
import os
import subprocess
import sys
from pathlib import Path

import umsgpack
from meshcat.servers.tree import SceneTree
from meshcat.servers.zmqserver import ZMQWebSocketBridge

LOOPBACK = "127.0.0.1"
ROOT = Path(__file__).resolve().parents[2]


class LoopbackBridge(ZMQWebSocketBridge):
    """meshcat's server with the web page (HTTP and websocket) on 127.0.0.1 only."""

    def make_app(self):
        app = super().make_app()
        listen = app.listen

        def listen_on_loopback(port, **kwargs):
            return listen(port, address=LOOPBACK, **kwargs)

        app.listen = listen_on_loopback
        return app


def start_server() -> tuple[subprocess.Popen, str, str]:
    """Start a loopback meshcat server process; return it, its ZeroMQ URL and its web URL.
    The server is killed when this process exits."""
    env = dict(
        os.environ,
        PYTHONPATH=os.pathsep.join([str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])]),
    )
    proc = subprocess.Popen(
        [sys.executable, "-u", "-m", "twin.viewing.meshcat_server"],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
        text=True,
    )
    urls = {}
    for line in proc.stdout:
        key, _, value = line.strip().partition("=")
        if key in ("zmq_url", "web_url"):
            urls[key] = value
        if len(urls) == 2:
            break
    if len(urls) != 2:
        proc.kill()
        raise RuntimeError(f"the meshcat server did not start (exit code {proc.wait()})")

    def cleanup() -> None:
        proc.kill()
        proc.wait()

    atexit.register(cleanup)
    return proc, urls["zmq_url"], urls["web_url"]


class _Reply:
    """Where the bridge's answers go instead of a ZeroMQ socket."""

    def __init__(self) -> None:
        self.last = b""

    def send(self, data: bytes) -> None:
        self.last = data


class RecordingWindow:
    """A stand-in for meshcat's ViewerWindow that keeps the scene in this process: the
    commands go into meshcat's scene tree, and :meth:`get_scene` returns meshcat's own
    self-contained HTML of it. No server, no socket."""

    def __init__(self) -> None:
        bridge = ZMQWebSocketBridge.__new__(ZMQWebSocketBridge)  # no sockets, no listening
        bridge.tree = SceneTree()
        bridge.websocket_pool = set()
        bridge.zmq_socket = _Reply()
        self._bridge = bridge
        self.web_url = None

    def send(self, command) -> None:
        """Apply one meshcat command to the scene tree."""
        data = command.lower()
        self._bridge.handle_zmq(
            [data["type"].encode("utf-8"), data["path"].encode("utf-8"), umsgpack.packb(data)]
        )

    def get_scene(self) -> str:
        """The scene as a self-contained HTML page."""
        self._bridge.handle_zmq([b"get_scene"])
        return self._bridge.zmq_socket.last.decode("utf-8")


def main() -> None:
    """Serve until killed; print the URLs as meshcat's server does."""
    bridge = LoopbackBridge()
    print(f"zmq_url={bridge.zmq_url}", flush=True)
    print(f"web_url={bridge.web_url}", flush=True)
    try:
        bridge.run()
    except KeyboardInterrupt:
        pass


if __name__ == "__main__":
    main()
