#!/usr/bin/env python3
"""Label a local image with the architecture its binaries are for: ``set-architecture.py IMAGE arm64``.

A Docker engine whose builder is the legacy one (Debian's docker.io 20.10 here; no buildx) labels
every image it builds or imports with its own architecture, even one whose files are arm64 (built
from an arm64 base through qemu-user-static): ``docker save`` it, set ``architecture`` in its
config (the layers are untouched), ``docker load`` it back under the same tag.
"""

import hashlib
import io
import json
import subprocess
import sys
import tarfile
import tempfile


def main() -> int:
    image, arch = sys.argv[1], sys.argv[2]
    with tempfile.TemporaryDirectory() as tmp:
        saved, loaded = f"{tmp}/saved.tar", f"{tmp}/loaded.tar"
        subprocess.run(["docker", "save", "-o", saved, image], check=True)
        with tarfile.open(saved) as src, tarfile.open(loaded, "w") as dst:
            manifest = json.load(src.extractfile("manifest.json"))
            old = manifest[0]["Config"]
            config = json.load(src.extractfile(old))
            config["architecture"] = arch
            config.pop("variant", None)
            data = json.dumps(config, separators=(",", ":")).encode()
            new = hashlib.sha256(data).hexdigest() + ".json"
            manifest[0]["Config"] = new
            for member in src:
                if member.name in (old, "manifest.json") or member.name.startswith(old.removesuffix(".json")) and member.isdir():
                    continue
                dst.addfile(member, src.extractfile(member) if member.isfile() else None)
            for name, payload in ((new, data), ("manifest.json", json.dumps(manifest).encode())):
                info = tarfile.TarInfo(name)
                info.size = len(payload)
                dst.addfile(info, io.BytesIO(payload))
        subprocess.run(["docker", "load", "-q", "-i", loaded], check=True, stdout=subprocess.DEVNULL)
    return 0


if __name__ == "__main__":
    sys.exit(main())
