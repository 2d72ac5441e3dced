"""Converts the textured shoe scans of the `scanned` evaluation row into assets/scans/.

    import_scans.py USD_ASSETS_DIR OUT_DIR

USD_ASSETS_DIR is a checkout of pablode/usd-assets (its materials-variants-shoe/ folder: the
Khronos glTF sample MaterialsVariantsShoe by Shopify, CC BY 4.0, converted to USD by guc). Each
of its three material variants becomes one object folder, OUT_DIR/materials-variants-shoe-NAME/
with model.obj, model.mtl and texture.jpg, in the procedural shoes' frame (data/shoe.rs): metres,
x from heel to toe, y to the left, z up, centred on its bounding box. The geometry of the three
is the same, so the evaluation's correspondences are exact across colourways too.
"""

import pathlib
import sys

import numpy as np
from PIL import Image
from pxr import Usd, UsdGeom

LENGTH_M = 0.28  # a men's EU 43 shoe; the asset's own unit is arbitrary (length 2.0)
TEXTURE_SIDE = 1024  # the source's 2048² maps, halved: the evaluation renders at most 640 wide
VARIANTS = {"beach": "diffuseBeach.jpg", "midnight": "diffuseMidnight.jpg",
            "street": "diffuseStreet.jpg"}


def main(src: pathlib.Path, out: pathlib.Path) -> None:
    shoe = src / "materials-variants-shoe"
    stage = Usd.Stage.Open(str(shoe / "MaterialsVariantsShoe.usdc"))
    assert UsdGeom.GetStageUpAxis(stage) == "Y"
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/Asset/Shoeobj/submesh"))
    points = np.array(mesh.GetPointsAttr().Get(), dtype=np.float64)
    counts = np.array(mesh.GetFaceVertexCountsAttr().Get())
    assert (counts == 3).all(), "triangles only"
    faces = np.array(mesh.GetFaceVertexIndicesAttr().Get()).reshape(-1, 3)
    assert mesh.GetOrientationAttr().Get() == "rightHanded"
    st = UsdGeom.PrimvarsAPI(mesh.GetPrim()).GetPrimvar("st")
    assert st.GetInterpolation() == "vertex" and not st.IsIndexed()
    uvs = np.array(st.Get(), dtype=np.float64)
    # The toe is the lower, longer end: the sole rises under the heel, so the end whose lowest
    # points sit higher is the heel (checked by eye on the renders of `tack render`).
    lo, hi = points.min(0), points.max(0)
    centre = (lo + hi) / 2
    points -= centre
    length = hi[0] - lo[0]
    ends = [points[points[:, 0] > 0.4 * length], points[points[:, 0] < -0.4 * length]]
    heights = [e[:, 1].max() for e in ends]
    if heights[0] > heights[1]:  # +x end is taller: the heel; turn the toe to +x
        points[:, [0, 2]] *= -1
    points *= LENGTH_M / length
    points = np.stack([points[:, 0], -points[:, 2], points[:, 1]], axis=1)  # y up → z up
    for name, texture in VARIANTS.items():
        folder = out / f"materials-variants-shoe-{name}"
        folder.mkdir(parents=True, exist_ok=True)
        Image.open(shoe / texture).convert("RGB").resize(
            (TEXTURE_SIDE, TEXTURE_SIDE), Image.LANCZOS).save(folder / "texture.jpg", quality=90)
        (folder / "model.mtl").write_text(
            f"# MaterialsVariantsShoe, variant {name} (Shopify, CC BY 4.0)\n"
            "newmtl shoe\nKd 1 1 1\nmap_Kd texture.jpg\n")
        lines = [f"# MaterialsVariantsShoe by Shopify, CC BY 4.0; variant {name}.",
                 "# Converted by scripts/import-scans: metres, x heel to toe, y left, z up.",
                 "mtllib model.mtl", "usemtl shoe"]
        lines += [f"v {x:.5f} {y:.5f} {z:.5f}" for x, y, z in points]
        lines += [f"vt {u:.5f} {v:.5f}" for u, v in uvs]
        lines += [f"f {a}/{a} {b}/{b} {c}/{c}" for a, b, c in faces + 1]
        (folder / "model.obj").write_text("\n".join(lines) + "\n")
    print(f"{len(points)} vertices, {len(faces)} triangles, {len(VARIANTS)} variants in {out}")


if __name__ == "__main__":
    main(pathlib.Path(sys.argv[1]), pathlib.Path(sys.argv[2]))
