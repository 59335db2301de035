"""A small Hugging Face Hub-protocol server for tests: stdlib only, files on disk.

The real ``huggingface_hub`` client (and LeRobot's dataset ``push_to_hub`` and loader)
talk to it exactly as they talk to huggingface.co: repo create, preupload (regular vs
LFS), NDJSON commits, the git-LFS batch API, repo/revision info, tree listings, refs,
branches, tags, ``resolve`` downloads with the Hub's headers, and the Hub's
``X-Error-Code`` errors. Commits have sha1 ids and keep their trees, so any old
revision (branch, tag, full or short commit id) stays readable.

It only ever listens on 127.0.0.1 (port 0 = a free port) and is meant to live for one
test session::

    with HubServer(tmp_path) as hub:
        env = {"HF_ENDPOINT": hub.url, "HF_TOKEN": "x", "HF_HUB_DISABLE_XET": "1", ...}

What it cannot stand in for: Xet storage, real authentication, CDN redirects, limits.
"""

from __future__ import annotations

import base64
import contextlib
import dataclasses
import fnmatch
import hashlib
import http.server
import itertools
import json
import os
import tempfile
import threading
import time
import traceback
import urllib.parse
import urllib.request
from collections.abc import Iterator
from pathlib import Path

#: The Hub's default ``.gitattributes``: files matching these go through LFS in ``auto`` mode.
LFS_PATTERNS = (
    "*.7z", "*.arrow", "*.bin", "*.bz2", "*.ckpt", "*.ftz", "*.gz", "*.h5", "*.joblib",
    "*.mlmodel", "*.model", "*.msgpack", "*.npy", "*.npz", "*.onnx", "*.ot", "*.parquet",
    "*.pb", "*.pickle", "*.pkl", "*.pt", "*.pth", "*.rar", "*.safetensors", "*.tar",
    "*.tflite", "*.tgz", "*.wasm", "*.xz", "*.zip", "*.zst", "*tfevents*",
    "*.mp4", "*.webm", "*.png", "*.jpg", "*.jpeg", "*.wav", "*.mp3",
)
GITATTRIBUTES = "".join(f"{p} filter=lfs diff=lfs merge=lfs -text\n" for p in LFS_PATTERNS).encode()

REPO_TYPES = {"models": "model", "datasets": "dataset", "spaces": "space", "kernels": "kernel"}
URL_PREFIXES = {"model": "", "dataset": "datasets/", "space": "spaces/", "kernel": "kernels/"}
UPLOAD_MODES = ("auto", "regular", "lfs")


def git_blob_oid(data: bytes) -> str:
    """The git object id of a blob (what the Hub reports as a regular file's ``oid``)."""
    return hashlib.sha1(b"blob %d\0" % len(data) + data).hexdigest()


def lfs_pointer(sha256: str, size: int) -> bytes:
    """The git-LFS pointer file that stands in the git tree for an LFS file."""
    return f"version https://git-lfs.github.com/spec/v1\noid sha256:{sha256}\nsize {size}\n".encode()


def _folder_oid(commit: Commit, path: str) -> str:
    """A stable id for a folder of a commit's tree (the Hub reports one per folder)."""
    return hashlib.sha1(f"{commit.oid}:{path}".encode()).hexdigest()


def _now_iso() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%S.000Z", time.gmtime())


@dataclasses.dataclass(frozen=True)
class Entry:
    """One file in a commit's tree; its bytes live in the blob store under ``sha256``."""

    size: int
    sha256: str
    lfs: bool

    def git_oid(self, data: bytes | None = None) -> str:
        if self.lfs:
            return git_blob_oid(lfs_pointer(self.sha256, self.size))
        assert data is not None
        return git_blob_oid(data)


@dataclasses.dataclass
class Commit:
    oid: str
    parent: str | None
    tree: dict[str, Entry]
    title: str
    message: str
    date: str


@dataclasses.dataclass
class Repo:
    type: str
    id: str
    private: bool
    created: str
    commits: dict[str, Commit] = dataclasses.field(default_factory=dict)
    branches: dict[str, str] = dataclasses.field(default_factory=dict)
    tags: dict[str, str] = dataclasses.field(default_factory=dict)
    lfs_objects: set[str] = dataclasses.field(default_factory=set)


@dataclasses.dataclass(frozen=True)
class Request:
    """One request as the server saw it (for tests to assert on)."""

    method: str
    path: str
    status: int


class ErrorAnswer(Exception):
    """An error answer in the Hub's own shape (status + ``X-Error-Code`` header)."""

    def __init__(self, status: int, message: str, code: str | None = None, headers: dict | None = None):
        super().__init__(message)
        self.status, self.message, self.code = status, message, code
        self.headers = headers or {}


def repo_not_found(repo_id: str) -> ErrorAnswer:
    return ErrorAnswer(404, f"Repository not found: {repo_id}", "RepoNotFound")


def revision_not_found(revision: str) -> ErrorAnswer:
    return ErrorAnswer(404, f"Invalid rev id: {revision}", "RevisionNotFound")


class HubServer:
    """The Hub protocol over files on disk; start with ``with HubServer(root) as hub``.

    Args:
        root: directory for the blob store (created if missing).
        upload_mode: what preupload answers: ``"auto"`` (LFS for the Hub's default
            ``.gitattributes`` patterns or files of ``lfs_threshold`` bytes or more),
            ``"regular"`` (everything inline in the commit) or ``"lfs"`` (everything via LFS).
        lfs_threshold: size in bytes from which ``auto`` mode picks LFS.
        tree_page_size: entries per page of a tree listing (the client follows ``Link``).
        namespace: the user that ``whoami`` reports and that owns repos created without one.
    """

    def __init__(
        self,
        root: str | os.PathLike,
        *,
        upload_mode: str = "auto",
        lfs_threshold: int = 10 * 1024 * 1024,
        tree_page_size: int = 1000,
        namespace: str = "ilflow-test",
    ):
        if upload_mode not in UPLOAD_MODES:
            raise ValueError(f"upload_mode must be one of {UPLOAD_MODES}, not {upload_mode!r}")
        self.root = Path(root)
        self.blobs = self.root / "blobs"
        self.blobs.mkdir(parents=True, exist_ok=True)
        self.upload_mode = upload_mode
        self.lfs_threshold = lfs_threshold
        self.tree_page_size = tree_page_size
        self.namespace = namespace
        self.repos: dict[tuple[str, str], Repo] = {}
        self.requests: list[Request] = []
        self.errors: list[str] = []  # server-side tracebacks (a bug here, not in the client)
        self.lfs_uploads: list[tuple[str, str]] = []  # (repo_id, sha256) of every LFS PUT
        self._lock = threading.RLock()
        self._counter = itertools.count()
        self._httpd: http.server.ThreadingHTTPServer | None = None
        self._thread: threading.Thread | None = None

    # ── lifecycle ─────────────────────────────────────────────────────

    @property
    def url(self) -> str:
        if self._httpd is None:
            raise RuntimeError("HubServer is not started")
        host, port = self._httpd.server_address[:2]
        return f"http://{host}:{port}"

    def start(self) -> HubServer:
        """Listen on 127.0.0.1 (a free port) and wait until the server answers."""
        handler = type("Handler", (_Handler,), {"hub": self})
        self._httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
        self._httpd.daemon_threads = True
        self._thread = threading.Thread(target=self._httpd.serve_forever, name="hubserver", daemon=True)
        self._thread.start()
        with urllib.request.urlopen(f"{self.url}/api/whoami-v2", timeout=10) as r:
            r.read()
        return self

    def stop(self) -> None:
        if self._httpd is not None:
            self._httpd.shutdown()
            self._httpd.server_close()
            self._httpd = None
        if self._thread is not None:
            self._thread.join(timeout=10)
            self._thread = None

    def __enter__(self) -> HubServer:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    @contextlib.contextmanager
    def forced_upload_mode(self, mode: str) -> Iterator[None]:
        """Answer preupload with ``mode`` inside the block (tests force both modes)."""
        if mode not in UPLOAD_MODES:
            raise ValueError(f"upload_mode must be one of {UPLOAD_MODES}, not {mode!r}")
        before, self.upload_mode = self.upload_mode, mode
        try:
            yield
        finally:
            self.upload_mode = before

    # ── inspection helpers for tests ──────────────────────────────────

    def repo(self, repo_id: str, repo_type: str = "model") -> Repo:
        with self._lock:
            return self.repos[(repo_type, repo_id)]

    def head(self, repo_id: str, repo_type: str = "model", revision: str = "main") -> str:
        """The commit id that ``revision`` of the repo points to."""
        with self._lock:
            return self._resolve(self.repo(repo_id, repo_type), revision).oid

    def file_bytes(self, repo_id: str, path: str, repo_type: str = "model", revision: str = "main") -> bytes:
        with self._lock:
            entry = self._resolve(self.repo(repo_id, repo_type), revision).tree[path]
        return self._read_blob(entry.sha256)

    def requests_since(self, mark: int) -> list[Request]:
        with self._lock:
            return list(self.requests[mark:])

    # ── state (callers hold the lock) ─────────────────────────────────

    def _url_of(self, repo: Repo) -> str:
        return f"{self.url}/{URL_PREFIXES[repo.type]}{repo.id}"

    def _store_blob(self, data: bytes) -> str:
        sha = hashlib.sha256(data).hexdigest()
        path = self.blobs / sha
        if not path.exists():
            fd, tmp = tempfile.mkstemp(dir=self.blobs, prefix=".in-")
            with os.fdopen(fd, "wb") as f:
                f.write(data)
            os.replace(tmp, path)
        return sha

    def _read_blob(self, sha256: str) -> bytes:
        return (self.blobs / sha256).read_bytes()

    def _new_commit(self, repo: Repo, parent: str | None, tree: dict[str, Entry], title: str, message: str) -> Commit:
        date = _now_iso()
        listing = "".join(f"{e.sha256} {e.size} {int(e.lfs)} {p}\n" for p, e in sorted(tree.items()))
        tree_oid = hashlib.sha1(listing.encode()).hexdigest()
        text = f"tree {tree_oid}\nparent {parent}\ndate {date} {next(self._counter)}\n\n{title}\n{message}"
        oid = hashlib.sha1(f"commit {len(text)}\0{text}".encode()).hexdigest()
        commit = Commit(oid=oid, parent=parent, tree=tree, title=title, message=message, date=date)
        repo.commits[oid] = commit
        return commit

    def _resolve(self, repo: Repo, revision: str) -> Commit:
        """A branch, a tag, ``refs/heads/x`` / ``refs/tags/x``, or a (short, >= 7) commit id."""
        name = revision
        for prefix, table in (("refs/heads/", repo.branches), ("refs/tags/", repo.tags)):
            if name.startswith(prefix) and name[len(prefix):] in table:
                return repo.commits[table[name[len(prefix):]]]
        if name in repo.branches:
            return repo.commits[repo.branches[name]]
        if name in repo.tags:
            return repo.commits[repo.tags[name]]
        if 7 <= len(name) <= 40 and all(c in "0123456789abcdef" for c in name):
            matches = [oid for oid in repo.commits if oid.startswith(name)]
            if len(matches) == 1:
                return repo.commits[matches[0]]
        raise revision_not_found(revision)

    def _mode_for(self, path: str, size: int) -> str:
        if size == 0:
            return "regular"
        if self.upload_mode != "auto":
            return self.upload_mode
        name = path.rsplit("/", 1)[-1]
        if size >= self.lfs_threshold or any(fnmatch.fnmatch(name, p) for p in LFS_PATTERNS):
            return "lfs"
        return "regular"

    def _entry_json(self, path: str, entry: Entry) -> dict:
        data = None if entry.lfs else self._read_blob(entry.sha256)
        out = {"type": "file", "oid": entry.git_oid(data), "size": entry.size, "path": path}
        if entry.lfs:
            out["lfs"] = {
                "oid": entry.sha256,
                "size": entry.size,
                "pointerSize": len(lfs_pointer(entry.sha256, entry.size)),
            }
        return out


# ── HTTP ─────────────────────────────────────────────────────────────


class _Handler(http.server.BaseHTTPRequestHandler):
    protocol_version = "HTTP/1.1"
    hub: HubServer  # set on the subclass that HubServer.start builds

    def log_message(self, format, *args):  # noqa: A002 - stdlib signature
        """Stay quiet: requests are recorded on ``hub.requests`` instead of stderr."""

    def do_GET(self):
        self._dispatch("GET")

    def do_HEAD(self):
        self._dispatch("HEAD")

    def do_POST(self):
        self._dispatch("POST")

    def do_PUT(self):
        self._dispatch("PUT")

    def do_DELETE(self):
        self._dispatch("DELETE")

    # ── plumbing ──────────────────────────────────────────────────────

    def _read_body(self) -> bytes:
        if self.headers.get("Transfer-Encoding", "").lower() == "chunked":
            chunks = []
            while True:
                size = int(self.rfile.readline().split(b";")[0].strip() or b"0", 16)
                if size == 0:
                    while self.rfile.readline() not in (b"\r\n", b"\n", b""):
                        pass
                    return b"".join(chunks)
                chunks.append(self.rfile.read(size))
                self.rfile.readline()
        length = int(self.headers.get("Content-Length") or 0)
        return self.rfile.read(length) if length else b""

    def _json_body(self) -> dict:
        raw = self.body
        if not raw:
            return {}
        if self.headers.get("Content-Type", "").startswith("application/x-www-form-urlencoded"):
            return {k: v if len(v) > 1 or k == "paths" else v[0] for k, v in urllib.parse.parse_qs(raw.decode()).items()}
        return json.loads(raw)

    def _send(self, status: int, body: bytes | dict | list | None = None, headers: dict | None = None) -> None:
        if isinstance(body, (dict, list)):
            body = json.dumps(body).encode()
            headers = {"Content-Type": "application/json", **(headers or {})}
        body = body or b""
        self.send_response(status)
        for k, v in (headers or {}).items():
            self.send_header(k, str(v))
        if "Content-Length" not in (headers or {}):
            self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)
        with self.hub._lock:
            self.hub.requests.append(Request(self.command, self.path, status))

    def _dispatch(self, method: str) -> None:
        self.body = self._read_body()
        parsed = urllib.parse.urlsplit(self.path)
        self.query = urllib.parse.parse_qs(parsed.query)
        self.segments = [urllib.parse.unquote(s) for s in parsed.path.split("/")[1:]]
        try:
            with self.hub._lock:
                self._route(method, parsed.path)
        except ErrorAnswer as e:
            headers = dict(e.headers)
            if e.code:
                headers["X-Error-Code"] = e.code
            headers["X-Error-Message"] = e.message
            self._send(e.status, {"error": e.message}, headers)
        except Exception:
            self.hub.errors.append(f"{method} {self.path}\n{traceback.format_exc()}")
            self._send(500, {"error": "hubserver bug; see HubServer.errors"})

    def _route(self, method: str, path: str) -> None:
        s = self.segments
        if path == "/api/whoami-v2":
            return self._whoami()
        if path == "/api/validate-yaml" and method == "POST":
            return self._validate_yaml()
        if path.startswith("/api/telemetry/"):
            return self._send(200, {})
        if path == "/api/agent-harnesses":  # huggingface_hub's user-agent detection registry
            return self._send(200, {"standardEnvVars": [], "harnesses": {}})
        if path == "/api/repos/create" and method == "POST":
            return self._create_repo()
        if path == "/api/repos/delete" and method == "DELETE":
            return self._delete_repo()
        if len(s) >= 3 and s[0] == "api" and s[1] in REPO_TYPES:
            return self._api(method, REPO_TYPES[s[1]], s[2:])
        if len(s) >= 2 and s[0] == "_lfs":
            return self._lfs_transfer(method, s[1:])
        repo_type, rest = "model", s
        if s and s[0] + "/" in URL_PREFIXES.values() and s[0]:
            repo_type, rest = REPO_TYPES[s[0]], s[1:]
        for n in (2, 1):
            if len(rest) > n + 1 and rest[n] == "resolve" and method in ("GET", "HEAD"):
                return self._resolve_file(repo_type, "/".join(rest[:n]), rest[n + 1], "/".join(rest[n + 2:]))
            if len(rest) >= n and rest[n - 1].endswith(".git") and rest[n:] == ["info", "lfs", "objects", "batch"]:
                repo_id = "/".join(rest[:n])[: -len(".git")]
                return self._lfs_batch(repo_type, repo_id)
        raise ErrorAnswer(404, f"hubserver does not serve {method} {path}")

    # ── repos ─────────────────────────────────────────────────────────

    def _require_token(self) -> None:
        if not self.headers.get("Authorization", "").startswith("Bearer "):
            raise ErrorAnswer(401, "Invalid credentials in Authorization header")

    def _find_repo(self, repo_type: str, repo_id: str) -> Repo:
        repo = self.hub.repos.get((repo_type, repo_id))
        if repo is None or (repo.private and not self.headers.get("Authorization")):
            raise repo_not_found(repo_id)
        return repo

    def _split_repo(self, repo_type: str, rest: list[str]) -> tuple[str, list[str]]:
        """Split ``user/name/action/...`` (or a namespace-less ``name/action/...``)."""
        if len(rest) >= 2 and (repo_type, f"{rest[0]}/{rest[1]}") in self.hub.repos:
            return f"{rest[0]}/{rest[1]}", rest[2:]
        if (repo_type, rest[0]) in self.hub.repos:
            return rest[0], rest[1:]
        return ("/".join(rest[:2]), rest[2:]) if len(rest) >= 2 else (rest[0], [])

    def _whoami(self) -> None:
        ns = self.hub.namespace
        self._send(200, {
            "type": "user", "id": "0" * 24, "name": ns, "fullname": ns, "orgs": [],
            "auth": {"type": "access_token", "accessToken": {"displayName": "test", "role": "write"}},
        })

    def _validate_yaml(self) -> None:
        content = self._json_body().get("content", "")
        if content.startswith("---") and "\n---" not in content[3:]:
            return self._send(400, {"errors": [{"message": "unterminated YAML front matter"}], "warnings": []})
        self._send(200, {"errors": [], "warnings": []})

    def _create_repo(self) -> None:
        self._require_token()
        body = self._json_body()
        repo_type = body.get("type") or "model"
        repo_id = f"{body.get('organization') or self.hub.namespace}/{body['name']}"
        key = (repo_type, repo_id)
        private = body.get("visibility") == "private" or bool(body.get("private"))
        if key in self.hub.repos:
            url = self.hub._url_of(self.hub.repos[key])
            return self._send(409, {"error": "You already created this repo", "url": url})
        repo = Repo(type=repo_type, id=repo_id, private=private, created=_now_iso())
        sha = self.hub._store_blob(GITATTRIBUTES)
        tree = {".gitattributes": Entry(size=len(GITATTRIBUTES), sha256=sha, lfs=False)}
        repo.branches["main"] = self.hub._new_commit(repo, None, tree, "initial commit", "").oid
        self.hub.repos[key] = repo
        self._send(200, {"url": self.hub._url_of(repo), "name": repo_id, "id": repo_id})

    def _delete_repo(self) -> None:
        self._require_token()
        body = self._json_body()
        repo_type = body.get("type") or "model"
        repo_id = f"{body.get('organization') or self.hub.namespace}/{body['name']}"
        if self.hub.repos.pop((repo_type, repo_id), None) is None:
            raise repo_not_found(repo_id)
        self._send(200, {})

    # ── /api/{type}s/{repo}/... ───────────────────────────────────────

    def _api(self, method: str, repo_type: str, rest: list[str]) -> None:
        repo_id, action = self._split_repo(repo_type, rest)
        repo = self._find_repo(repo_type, repo_id)
        verb = action[0] if action else ""
        arg = "/".join(action[1:])
        if method == "GET" and verb == "":
            return self._repo_info(repo, "main")
        if method == "GET" and verb == "revision":
            return self._repo_info(repo, arg)
        if method == "GET" and verb == "tree":
            return self._tree(repo, action[1], "/".join(action[2:]))
        if method == "POST" and verb == "paths-info":
            return self._paths_info(repo, arg)
        if method == "GET" and verb == "refs":
            return self._refs(repo)
        if method == "GET" and verb == "commits":
            return self._commits(repo, arg)
        if method == "POST" and verb == "preupload":
            return self._preupload(repo, arg)
        if method == "POST" and verb == "commit":
            return self._commit(repo, arg)
        if verb == "branch" and method in ("POST", "DELETE"):
            return self._branch(method, repo, arg)
        if verb == "tag" and method in ("POST", "DELETE"):
            return self._tag(method, repo, arg)
        raise ErrorAnswer(404, f"hubserver does not serve {method} {self.path}")

    def _repo_info(self, repo: Repo, revision: str) -> None:
        commit = self.hub._resolve(repo, revision)
        blobs = self.query.get("blobs", ["false"])[0].lower() in ("1", "true")
        siblings = []
        for path, entry in sorted(commit.tree.items()):
            sibling: dict = {"rfilename": path}
            if blobs:
                info = self.hub._entry_json(path, entry)
                sibling.update(size=info["size"], blobId=info["oid"])
                if entry.lfs:
                    sibling["lfs"] = {"size": entry.size, "sha256": entry.sha256, "pointerSize": info["lfs"]["pointerSize"]}
            siblings.append(sibling)
        info = {
            "_id": hashlib.sha1(repo.id.encode()).hexdigest()[:24], "id": repo.id,
            "author": repo.id.split("/")[0] if "/" in repo.id else None,
            "sha": commit.oid, "lastModified": commit.date, "createdAt": repo.created,
            "private": repo.private, "gated": False, "disabled": False, "downloads": 0, "likes": 0,
            "tags": [], "siblings": siblings,
        }
        if repo.type == "model":
            info["modelId"] = repo.id
        self._send(200, info)

    def _tree(self, repo: Repo, revision: str, prefix: str) -> None:
        commit = self.hub._resolve(repo, revision)
        recursive = self.query.get("recursive", ["false"])[0].lower() in ("1", "true")
        prefix = prefix.strip("/")
        base = prefix + "/" if prefix else ""
        if prefix and not any(p.startswith(base) for p in commit.tree):
            if prefix in commit.tree:
                entries = [self.hub._entry_json(prefix, commit.tree[prefix])]
                return self._send(200, entries)
            raise ErrorAnswer(404, f"Entry not found: {prefix}", "EntryNotFound", {"X-Repo-Commit": commit.oid})
        files, folders = [], set()
        for path, entry in sorted(commit.tree.items()):
            if not path.startswith(base):
                continue
            parts = path[len(base):].split("/")
            for i in range(1, len(parts)):
                if recursive or i == 1:
                    folders.add(base + "/".join(parts[:i]))
            if recursive or len(parts) == 1:
                files.append(self.hub._entry_json(path, entry))
        dirs = [
            {"type": "directory", "oid": _folder_oid(commit, d), "size": 0, "path": d}
            for d in sorted(folders)
        ]
        listing = dirs + files
        limit = min(int(self.query.get("limit", [self.hub.tree_page_size])[0]), self.hub.tree_page_size)
        start = int(self.query.get("cursor", ["0"])[0])
        page = listing[start : start + limit]
        headers = {}
        if start + limit < len(listing):
            query = {k: v[0] for k, v in self.query.items()}
            query["cursor"] = str(start + limit)
            path = urllib.parse.urlsplit(self.path).path
            headers["Link"] = f'<{self.hub.url}{path}?{urllib.parse.urlencode(query)}>; rel="next"'
        self._send(200, page, headers)

    def _paths_info(self, repo: Repo, revision: str) -> None:
        commit = self.hub._resolve(repo, revision)
        paths = self._json_body().get("paths", [])
        paths = [paths] if isinstance(paths, str) else paths
        out = []
        for p in paths:
            p = p.strip("/")
            if p in commit.tree:
                out.append(self.hub._entry_json(p, commit.tree[p]))
            elif any(q.startswith(p + "/") for q in commit.tree):
                out.append({"type": "directory", "oid": _folder_oid(commit, p), "size": 0, "path": p})
        self._send(200, out)

    def _refs(self, repo: Repo) -> None:
        def refs(table: dict[str, str], kind: str) -> list[dict]:
            return [{"name": n, "ref": f"refs/{kind}/{n}", "targetCommit": c} for n, c in sorted(table.items())]

        out = {"branches": refs(repo.branches, "heads"), "converts": [], "tags": refs(repo.tags, "tags")}
        if self.query.get("include_prs"):
            out["pullRequests"] = []
        self._send(200, out)

    def _commits(self, repo: Repo, revision: str) -> None:
        commit, out = self.hub._resolve(repo, revision), []
        while commit is not None:
            out.append({
                "id": commit.oid, "title": commit.title, "message": commit.message,
                "authors": [{"user": self.hub.namespace}], "date": commit.date,
            })
            commit = repo.commits.get(commit.parent) if commit.parent else None
        self._send(200, out)

    def _branch(self, method: str, repo: Repo, branch: str) -> None:
        self._require_token()
        if method == "DELETE":
            if repo.branches.pop(branch, None) is None:
                raise revision_not_found(branch)
            return self._send(200, {})
        if branch in repo.branches:
            raise ErrorAnswer(409, f"Reference already exists: refs/heads/{branch}")
        start = self._json_body().get("startingPoint") or "main"
        repo.branches[branch] = self.hub._resolve(repo, start).oid
        self._send(200, {})

    def _tag(self, method: str, repo: Repo, arg: str) -> None:
        self._require_token()
        if method == "DELETE":
            if repo.tags.pop(arg, None) is None:
                raise revision_not_found(arg)
            return self._send(200, {})
        tag = self._json_body()["tag"]
        if tag in repo.tags:
            raise ErrorAnswer(409, f"Tag already exists: {tag}")
        repo.tags[tag] = self.hub._resolve(repo, arg).oid
        self._send(200, {})

    # ── upload ────────────────────────────────────────────────────────

    def _branch_head(self, repo: Repo, revision: str) -> Commit:
        if revision not in repo.branches:
            raise revision_not_found(revision)
        return repo.commits[repo.branches[revision]]

    def _preupload(self, repo: Repo, revision: str) -> None:
        self._require_token()
        head = self._branch_head(repo, revision)
        files = []
        for f in self._json_body().get("files", []):
            mode = self.hub._mode_for(f["path"], int(f["size"]))
            answer = {"path": f["path"], "uploadMode": mode, "shouldIgnore": False}
            existing = head.tree.get(f["path"])
            if existing is not None:
                # The client skips an unchanged file by comparing this oid with its own:
                # sha256 for an LFS upload, the git blob sha1 for a regular one.
                answer["oid"] = existing.sha256 if mode == "lfs" else git_blob_oid(self.hub._read_blob(existing.sha256))
            files.append(answer)
        self._send(200, {"files": files, "commitOid": head.oid})

    def _commit(self, repo: Repo, revision: str) -> None:
        self._require_token()
        if self.query.get("create_pr"):
            raise ErrorAnswer(400, "hubserver does not support pull requests")
        head = self._branch_head(repo, revision)
        lines = [json.loads(line) for line in self.body.splitlines() if line.strip()]
        if not lines or lines[0].get("key") != "header":
            raise ErrorAnswer(400, "commit payload must start with a header line")
        header = lines[0]["value"]
        parent = header.get("parentCommit")
        if parent and not head.oid.startswith(parent):
            raise ErrorAnswer(412, f"A commit has happened since {parent}; head is {head.oid}")
        tree = dict(head.tree)
        for line in lines[1:]:
            key, value = line["key"], line["value"]
            path = value["path"].strip("/")
            if key == "file":
                if value.get("encoding", "base64") != "base64":
                    raise ErrorAnswer(400, f"unsupported encoding {value.get('encoding')!r}")
                data = base64.b64decode(value["content"])
                tree[path] = Entry(size=len(data), sha256=self.hub._store_blob(data), lfs=False)
            elif key == "lfsFile":
                if value.get("algo", "sha256") != "sha256" or value["oid"] not in repo.lfs_objects:
                    raise ErrorAnswer(422, f"LFS object {value['oid']} for {path} was never uploaded")
                size = (self.hub.blobs / value["oid"]).stat().st_size
                tree[path] = Entry(size=size, sha256=value["oid"], lfs=True)
            elif key == "deletedFile":
                if tree.pop(path, None) is None:
                    raise ErrorAnswer(404, f"A file with this name doesn't exist: {path}", "EntryNotFound")
            elif key == "deletedFolder":
                gone = [p for p in tree if p.startswith(path + "/")]
                if not gone:
                    raise ErrorAnswer(404, f"A folder with this name doesn't exist: {path}", "EntryNotFound")
                for p in gone:
                    del tree[p]
            else:
                raise ErrorAnswer(400, f"hubserver does not support commit operation {key!r}")
        commit = self.hub._new_commit(repo, head.oid, tree, header.get("summary", ""), header.get("description", ""))
        repo.branches[revision] = commit.oid
        url = f"{self.hub._url_of(repo)}/commit/{commit.oid}"
        answer = {"success": True, "commitOid": commit.oid, "commitUrl": url, "hookOutput": "", "pullRequestUrl": None}
        self._send(200, answer)

    # ── git-LFS ───────────────────────────────────────────────────────

    def _lfs_batch(self, repo_type: str, repo_id: str) -> None:
        self._require_token()
        repo = self._find_repo(repo_type, repo_id)
        body = self._json_body()
        if body.get("operation") != "upload":
            raise ErrorAnswer(400, "hubserver's LFS batch API only uploads")
        objects = []
        for obj in body.get("objects", []):
            oid, size = obj["oid"], int(obj["size"])
            answer = {"oid": oid, "size": size, "authenticated": True}
            if oid not in repo.lfs_objects:
                href = f"{self.hub.url}/_lfs/{repo.type}/{urllib.parse.quote(repo.id, safe='')}/{oid}/{size}"
                answer["actions"] = {"upload": {"href": href}, "verify": {"href": href + "/verify", "header": {}}}
            objects.append(answer)
        self._send(200, {"transfer": "basic", "objects": objects}, {"Content-Type": "application/vnd.git-lfs+json"})

    def _lfs_transfer(self, method: str, rest: list[str]) -> None:
        repo_type, repo_id, oid, size = rest[0], rest[1], rest[2], int(rest[3])
        repo = self._find_repo(repo_type, repo_id)
        if method == "PUT" and len(rest) == 4:
            if hashlib.sha256(self.body).hexdigest() != oid or len(self.body) != size:
                raise ErrorAnswer(400, f"uploaded bytes do not match LFS object {oid} ({size} bytes)")
            self.hub._store_blob(self.body)
            repo.lfs_objects.add(oid)
            self.hub.lfs_uploads.append((repo.id, oid))
            return self._send(200)
        if method == "POST" and rest[4:] == ["verify"]:
            self._require_token()
            if oid not in repo.lfs_objects or self._json_body().get("oid") != oid:
                raise ErrorAnswer(404, f"LFS object {oid} not found", "EntryNotFound")
            return self._send(200, {})
        raise ErrorAnswer(404, f"hubserver does not serve {method} {self.path}")

    # ── download ──────────────────────────────────────────────────────

    def _resolve_file(self, repo_type: str, repo_id: str, revision: str, path: str) -> None:
        repo = self._find_repo(repo_type, repo_id)
        commit = self.hub._resolve(repo, revision)
        entry = commit.tree.get(path)
        if entry is None:
            raise ErrorAnswer(404, f"Entry not found: {path}", "EntryNotFound", {"X-Repo-Commit": commit.oid})
        data = self.hub._read_blob(entry.sha256)
        headers = {
            "X-Repo-Commit": commit.oid,
            "ETag": f'"{entry.git_oid(data)}"',
            "Accept-Ranges": "bytes",
            "Content-Type": "application/octet-stream",
        }
        if entry.lfs:
            headers["X-Linked-Etag"] = f'"{entry.sha256}"'
            headers["X-Linked-Size"] = str(entry.size)
        status = 200
        range_header = self.headers.get("Range")
        if range_header and range_header.startswith("bytes="):
            first, _, last = range_header[len("bytes="):].partition("-")
            start = int(first) if first else max(len(data) - int(last), 0)
            end = int(last) if first and last else len(data) - 1
            if start >= len(data):
                raise ErrorAnswer(416, "Requested range not satisfiable", headers={"Content-Range": f"bytes */{len(data)}"})
            headers["Content-Range"] = f"bytes {start}-{end}/{len(data)}"
            data, status = data[start : end + 1], 206
        self._send(status, data, headers)


if __name__ == "__main__":
    import argparse

    parser = argparse.ArgumentParser(description="Serve the Hub protocol on 127.0.0.1 for manual testing.")
    parser.add_argument("root", help="directory for the blob store")
    parser.add_argument("--upload-mode", default="auto", choices=UPLOAD_MODES)
    args = parser.parse_args()
    with HubServer(args.root, upload_mode=args.upload_mode) as server:
        print(f"HF_ENDPOINT={server.url}", flush=True)
        threading.Event().wait()
