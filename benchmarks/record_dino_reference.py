"""Record what DINO's own ViT computes, so tests/test_vit.py can check minizero/vit.py against it.

Builds a small ViT with DINO's own code (vision_transformer.py of a github.com/facebookresearch/dino checkout: width
64, one 64-dim head, 2 blocks, patch 8, trained grid 4 x 4, i.e. 32 px, qkv bias, LayerNorm eps 1e-6, as its
vit_small/vit_base), and one with DINOv2's (dinov2/models/vision_transformer.py of github.com/facebookresearch/dinov2:
the same sizes with layer scale and 2 register tokens, as its *_reg hub models: antialiased interpolation, no
offset), gives them seeded random weights, and saves one file (~0.7 MB) holding, for prefix "" (DINO) and "v2_":

    state      the ViT's state dict, in the published key layout (the file the test loads through minizero/vit.py)
    x32, x64   ImageNet-normalised input images [2, 3, 32, 32] and [2, 3, 64, 64]
    out32      the last block's patch tokens at 32 px (the trained grid)             [2, 16, 64]
    out64      the same at 64 px, where the model interpolates its position embedding  [2, 64, 64]
    commit     the checkout's git commit

Run: python benchmarks/record_dino_reference.py --dino ~/dino --dinov2 ~/dinov2 --out data/reference/dino_vit_reference.pt
"""
import argparse
import os
import subprocess
import sys
from functools import partial

import torch
import torch.nn as nn


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--dino", required=True, help="a checkout of github.com/facebookresearch/dino")
    p.add_argument("--dinov2", required=True, help="a checkout of github.com/facebookresearch/dinov2")
    p.add_argument("--out", default="data/reference/dino_vit_reference.pt")
    a = p.parse_args(argv)
    sys.path.insert(0, a.dino)
    import vision_transformer as vt  # DINO's own module

    sys.path.insert(0, a.dinov2)
    from dinov2.models.vision_transformer import DinoVisionTransformer  # DINOv2's own module

    torch.manual_seed(0)
    x32, x64 = torch.randn(2, 3, 32, 32), torch.randn(2, 3, 64, 64)
    dino = vt.VisionTransformer(img_size=[32], patch_size=8, embed_dim=64, depth=2, num_heads=1, mlp_ratio=4,
                                qkv_bias=True, norm_layer=partial(nn.LayerNorm, eps=1e-6))
    dinov2 = DinoVisionTransformer(img_size=32, patch_size=8, embed_dim=64, depth=2, num_heads=1, init_values=1.0,
                                   num_register_tokens=2, interpolate_antialias=True, interpolate_offset=0.0,
                                   block_chunks=0)
    blob = {}
    for prefix, vit, tokens, skip, repo in (("", dino, dino.prepare_tokens, 1, a.dino),
                                             ("v2_", dinov2, dinov2.prepare_tokens_with_masks, 3, a.dinov2)):
        vit.eval()
        with torch.no_grad():
            for w in vit.parameters():  # the inits leave cls, pos and biases near zero: make every weight matter
                w.add_(torch.randn_like(w) * 0.2)

        def last_block_patches(x):
            with torch.no_grad():
                t = tokens(x)
                for block in vit.blocks:
                    t = block(t)
            return t[:, skip:]

        commit = subprocess.run(["git", "-C", repo, "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
        blob.update({f"{prefix}state": vit.state_dict(), f"{prefix}out32": last_block_patches(x32),
                     f"{prefix}out64": last_block_patches(x64), f"{prefix}commit": commit})
    blob.update(x32=x32, x64=x64)
    os.makedirs(os.path.dirname(os.path.abspath(a.out)), exist_ok=True)
    torch.save(blob, a.out)
    print(f"wrote {a.out}: DINO {blob['commit'][:12] or '(no git)'}, DINOv2 {blob['v2_commit'][:12] or '(no git)'}, "
          f"out32 {tuple(blob['out32'].shape)}, out64 {tuple(blob['out64'].shape)}")


if __name__ == "__main__":
    main()
