// Chunk decompression for @mcap/core readers (zstd via fzstd, lz4 via lz4js), shared by the checks here.
import { decompress as zstdDecompress } from "fzstd";
import lz4 from "lz4js";

export const decompressHandlers = {
  zstd: (buffer, size) => zstdDecompress(buffer, new Uint8Array(Number(size))),
  lz4: (buffer, size) => {
    const out = new Uint8Array(Number(size));
    const n = lz4.decompressFrame(buffer, out);
    return out.subarray(0, n);
  },
};
