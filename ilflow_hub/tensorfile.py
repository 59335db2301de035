"""Write a safetensors file like every other output: write errors are ``OSError`` s, the mode follows the umask.

``safetensors.torch.save_file`` reports a full disk as its own ``SafetensorError`` ("I/O
error: No space left on device"), which the handlers for failed writes
(:func:`ilflow_hub.atomic.atomic_dir`) do not catch, and it writes through a private
temporary file that it renames, so the file ends up 0600 whatever the umask.
:func:`save_safetensors` is the one place that turns both into what a plain ``open``
would do.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

from ilflow_hub.atomic import published_mode


def save_safetensors(tensors: dict, path: str | os.PathLike, metadata: dict[str, str] | None = None) -> Path:
    """Write ``tensors`` (name → contiguous ``torch.Tensor``) to ``path``; return it.

    Args:
        tensors: the tensors, by name.
        path: the file to write (replaced if it exists).
        metadata: string-to-string metadata for the header.

    Raises:
        OSError: the file could not be written (a full disk, a read-only filesystem), with
            its errno where the library reports one.
    """
    from safetensors import SafetensorError
    from safetensors.torch import save_file

    path = Path(path)
    try:
        save_file(tensors, str(path), metadata=metadata)
    except SafetensorError as e:
        message = str(e)
        if "I/O error" not in message:
            raise  # not a write failure: a bug in what was passed
        code = re.search(r"\(os error (\d+)\)", message)
        if code:  # without the file name: inside atomic_dir it is a temporary path
            raise OSError(int(code.group(1)), os.strerror(int(code.group(1)))) from e
        raise OSError(message) from e
    os.chmod(path, published_mode(directory=False))
    return path
