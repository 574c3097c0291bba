"""How the featurize stage runs its encoder: in true float32 (``float32_compute``), with the
next batch decoded beside the encoder's pass (``prefetched``)."""

from __future__ import annotations

import contextlib
import queue
import threading
from collections.abc import Iterable, Iterator

import torch


@contextlib.contextmanager
def float32_compute() -> Iterator[None]:
    """Run the block in true float32: no autocast, no TF32 (CUDA convolutions and matmuls
    default to or may be set to TF32, which changes the features at the 1e-3 level)."""
    matmul, cudnn = torch.get_float32_matmul_precision(), torch.backends.cudnn.allow_tf32
    torch.set_float32_matmul_precision("highest")
    torch.backends.cudnn.allow_tf32 = False
    try:
        with contextlib.ExitStack() as stack:
            stack.enter_context(torch.autocast("cpu", enabled=False))
            if torch.cuda.is_available():
                stack.enter_context(torch.autocast("cuda", enabled=False))
            yield
    finally:
        torch.set_float32_matmul_precision(matmul)
        torch.backends.cudnn.allow_tf32 = cudnn


def prefetched(items: Iterable, depth: int = 2) -> Iterator:
    """``items`` produced by a background thread up to ``depth`` ahead of the consumer: with no
    loader processes, decoding the next batch (PyAV decodes without the GIL) overlaps the
    encoder's pass over this one (torch and OpenVINO also run without it). An exception in the
    producer is raised here; a consumer that stops early stops the producer."""
    q: queue.Queue = queue.Queue(maxsize=depth)
    stop = threading.Event()
    done = object()

    def put(entry) -> bool:
        """Queue ``entry`` unless the consumer has stopped (then it never takes one again)."""
        while not stop.is_set():
            try:
                q.put(entry, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def produce():
        try:
            for item in items:
                if not put((item, None)):
                    return
            put((done, None))
        except BaseException as e:  # noqa: BLE001 - re-raised in the consumer
            put((done, e))

    thread = threading.Thread(target=produce, name="featurize-prefetch", daemon=True)
    thread.start()
    try:
        while True:
            item, error = q.get()
            if item is done:
                if error is not None:
                    raise error
                return
            yield item
    finally:
        stop.set()
        thread.join()
