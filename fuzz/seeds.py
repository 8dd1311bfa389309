#!/usr/bin/env python3
# Seeds for `cargo fuzz run intake`: python3 fuzz/seeds.py tests/corpus fuzz/corpus/intake
# Windows of the recorded corpus in the libFuzzer target's format: per datagram, a byte of ms since
# the last, a byte of length, the bytes.
import struct, sys, pathlib
out = pathlib.Path(sys.argv[2]); out.mkdir(parents=True, exist_ok=True)
n = 0
for f in sorted(pathlib.Path(sys.argv[1]).glob("*.mavdg")):
    data = f.read_bytes()[len(b"slungload datagrams 1\n"):]
    grams, i = [], 0
    while i < len(data):
        t, l = struct.unpack("<IH", data[i:i + 6]); grams.append((t, data[i + 6:i + 6 + l])); i += 6 + l
    for start in range(0, len(grams) - 48, 48):
        seed, last = bytearray(), grams[start][0]
        for t, b in grams[start:start + 48]:
            if len(b) > 255: continue
            seed += bytes([min(255, (t - last) // 1000), len(b)]) + b; last = t
        (out / f"{f.stem}-{start}").write_bytes(seed); n += 1
print(n, "seeds")
