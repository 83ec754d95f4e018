"""The selection step in vectorised PyTorch: any device, and the reference for the compiled CPU
kernels of ``selection_kernels`` (the same keys, so both give the same fragments).

``coverage``: every candidate face is tested on the pixel centres of a small power-of-two tile
holding its box (one matrix product per tile shape evaluates its planes) and a z-buffer
(``scatter_reduce`` over packed int64 keys: inverse-depth bits, then face id) keeps the
front-most covering face of each pixel. ``nearest_edges``: the pixels within the blur radius of
each silhouette edge are enumerated and the nearest edge of each is kept. No gradients here;
``rasterize`` recomputes what is differentiable.
"""

from __future__ import annotations

import torch

from .selection_kernels import _LOW_BITS, _NO_KEY  # one key format for both selection paths

TILES = (2, 4, 8, 16)
TILE_PAD = TILES[-1] - 1


def pixel_pairs(
    u_min: torch.Tensor, u_max: torch.Tensor, v_min: torch.Tensor, v_max: torch.Tensor, height: int, width: int
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Enumerate the pixel centres inside each item's box: (item, column, row) per pair."""
    col0 = torch.ceil(u_min).clamp(0, width).to(torch.int32)
    col1 = torch.floor(u_max).clamp(-1, width - 1).to(torch.int32)
    row0 = torch.ceil(v_min).clamp(0, height).to(torch.int32)
    row1 = torch.floor(v_max).clamp(-1, height - 1).to(torch.int32)
    num_cols = (col1 - col0 + 1).clamp(min=0)
    count = num_cols * (row1 - row0 + 1).clamp(min=0)
    items = torch.nonzero(count).squeeze(1)
    count = count.index_select(0, items)
    total = int(count.sum())
    item_of_pair = torch.repeat_interleave(
        torch.arange(items.shape[0], device=u_min.device, dtype=torch.int32), count, output_size=total
    )
    starts = torch.cumsum(count, 0, dtype=torch.int32) - count
    offset = torch.arange(total, device=u_min.device, dtype=torch.int32) - starts.index_select(0, item_of_pair)
    cols = num_cols.index_select(0, items).index_select(0, item_of_pair)
    row_in_box = torch.div(offset, cols, rounding_mode="floor")
    col = col0.index_select(0, items).index_select(0, item_of_pair) + offset - row_in_box * cols
    row = row0.index_select(0, items).index_select(0, item_of_pair) + row_in_box
    return items.index_select(0, item_of_pair), col, row


def _float_key(values: torch.Tensor, low: torch.Tensor) -> torch.Tensor:
    """Pack non-negative float32 values (high bits) and ids (low bits) into sortable int64."""
    bits = values.to(torch.float32).contiguous().view(torch.int32).to(torch.int64)
    return (bits << 32) | low


def coverage(
    candidates, weights: torch.Tensor, tolerance: torch.Tensor, batch: int, height: int, width: int, num_faces: int
):
    """Front-most covering face per pixel centre, from the candidates' weight planes (3, 3, Nf):
    covered image (B*H*W,) bool, covered pixels (Nc,) and their faces (Nc,) as rows of the
    candidates' face_ids."""
    device = weights.device
    face_ids = candidates.face_ids
    col0, col1, row0, row1 = candidates.box
    # Four planes a face in tile coordinates, value = c + a * du + b * dv: the three weights
    # (the centre is inside when all are >= 0, up to ``_tolerance``) and their sum, the
    # inverse depth.
    # The z-buffer has ``TILE_PAD`` spare columns and rows, so that a tile reaching past the
    # image's right or bottom border needs no clipping; they are cut off at the end.
    padded_width, padded_height = width + TILE_PAD, height + TILE_PAD
    face_pixel = ((face_ids // num_faces) * padded_height + row0.long()) * padded_width + col0.long()
    # Faces are grouped by the tile (power-of-two columns x rows) that holds their box. Each
    # group is tested on whole tiles with one matrix product (no per-candidate gathers); the
    # few faces too large for any tile enumerate their boxes pair by pair.
    tile_sizes = torch.tensor(TILES, device=device, dtype=col0.dtype)
    size_u = torch.bucketize(col1 - col0 + 1, tile_sizes)  # index into TILES, len(TILES) if larger
    size_v = torch.bucketize(row1 - row0 + 1, tile_sizes)
    group = size_u * (len(TILES) + 1) + size_v
    order = torch.sort(group.to(torch.int32), stable=True).indices
    counts = torch.bincount(group, minlength=(len(TILES) + 1) ** 2).tolist()
    # In group order and plane-major, so that a group is a slice and each plane's values over
    # the group's tiles come out as one contiguous block: (4 planes, Nf, c / a / b).
    planes = torch.cat([torch.stack([weights[0] + tolerance, weights[1], weights[2]]), weights.sum(1, keepdim=True)], 1)
    planes = planes.transpose(0, 1).reshape(12, -1).gather(1, order[None].expand(12, -1))
    planes = planes.reshape(4, 3, -1).transpose(1, 2).contiguous()
    face_pixel = face_pixel.index_select(0, order)
    pixels, keys = [], []
    large = []
    start = 0
    for index, count in enumerate(counts):
        members = slice(start, start + count)
        start += count
        if count == 0:
            continue
        which_u, which_v = divmod(index, len(TILES) + 1)
        if which_u == len(TILES) or which_v == len(TILES):
            large.append(torch.arange(members.start, members.stop, device=device))
            continue
        tile_u, tile_v = TILES[which_u], TILES[which_v]
        cells = tile_u * tile_v
        offsets = torch.arange(cells, device=device)
        off_u, off_v = offsets % tile_u, offsets // tile_u
        grid = torch.stack([torch.ones(cells, device=device), off_u.float(), off_v.float()])
        values = torch.matmul(planes[:, members], grid).reshape(4, count * cells)
        inside = torch.minimum(torch.minimum(values[0], values[1]), values[2]) >= 0
        hit = torch.nonzero(inside).squeeze(1)
        hit_face = hit >> (cells.bit_length() - 1)
        cell_pixel = off_v * padded_width + off_u
        pixels.append(face_pixel[members].index_select(0, hit_face) + cell_pixel.index_select(0, hit & (cells - 1)))
        keys.append(_float_key(values[3].index_select(0, hit), order[members].index_select(0, hit_face)))
    if large:
        position = torch.cat(large)  # in group order
        large_ids = order.index_select(0, position)
        item, col, row = pixel_pairs(
            col0.index_select(0, large_ids),
            col1.index_select(0, large_ids),
            row0.index_select(0, large_ids),
            row1.index_select(0, large_ids),
            height,
            width,
        )
        item = item.long()
        face_row = large_ids.index_select(0, item)
        plane = planes.index_select(1, position.index_select(0, item))  # (4, n, 3)
        values = (
            plane[..., 0]
            + plane[..., 1] * (col - col0.index_select(0, face_row))
            + plane[..., 2] * (row - row0.index_select(0, face_row))
        )
        inside = torch.nonzero((values[:3] >= 0).all(0)).squeeze(1)
        front_row = face_row.index_select(0, inside)
        pixels.append(
            ((face_ids.index_select(0, front_row) // num_faces) * padded_height + row.index_select(0, inside))
            * padded_width
            + col.index_select(0, inside)
        )
        keys.append(_float_key(values[3].index_select(0, inside), front_row))
    # Inverse depth is the high half of the key, so the largest key is the front-most face.
    zbuffer = torch.zeros(batch * padded_height * padded_width, dtype=torch.int64, device=device)
    if pixels:
        zbuffer.scatter_reduce_(0, torch.cat(pixels), torch.cat(keys), reduce="amax")
    zbuffer = zbuffer.view(batch, padded_height, padded_width)[:, :height, :width].reshape(-1)
    covered_image = zbuffer > 0
    covered_pixel = torch.nonzero(covered_image).squeeze(1)
    covered_row = zbuffer.index_select(0, covered_pixel) & _LOW_BITS
    return covered_image, covered_pixel, covered_row


def nearest_edges(u, v, front, facing, neighbour, covered_image, batch: int, height: int, width: int, radius: float):
    """Nearest silhouette edge within ``radius`` of each pixel centre, or None when there is
    none: (pixels (Ne,), owning faces (Ne,) as flat B*F indices, edge slots (Ne,))."""
    device = u.device
    num_faces = neighbour.shape[0]
    num_pixels = batch * height * width
    # Silhouette edges: a drawn face next to a face that is not drawn (back-facing or culled),
    # missing (a boundary edge), or drawn from its other side (a fold of a double-sided mesh).
    index = neighbour.clamp(min=0).reshape(1, -1).expand(batch, -1)
    front_bf, facing_bf = front.reshape(batch, num_faces), facing.reshape(batch, num_faces)
    neighbour_front = front_bf.gather(1, index).reshape(batch, num_faces, 3) & (neighbour >= 0)
    neighbour_facing = facing_bf.gather(1, index).reshape(batch, num_faces, 3)
    contour = (front_bf[..., None] & (~neighbour_front | (neighbour_facing != facing_bf[..., None]))).reshape(-1, 3)
    edge_face_ids, edge_slots = torch.nonzero(contour, as_tuple=True)
    if radius <= 0 or edge_face_ids.numel() == 0:
        return None
    faces_total = batch * num_faces
    u_flat, v_flat = u.reshape(-1), v.reshape(-1)  # row-major (3 corners, B*F)
    first = edge_slots * faces_total + edge_face_ids
    second = ((edge_slots + 1) % 3) * faces_total + edge_face_ids
    third = ((edge_slots + 2) % 3) * faces_total + edge_face_ids
    start_u, start_v = u_flat.index_select(0, first), v_flat.index_select(0, first)
    along_u = u_flat.index_select(0, second) - start_u
    along_v = v_flat.index_select(0, second) - start_v
    length_sq = (along_u * along_u + along_v * along_v).clamp(min=1e-12)
    # The unit normal pointing away from the face's third corner: the edge's outside.
    out_u, out_v = along_v / length_sq.sqrt(), -along_u / length_sq.sqrt()
    side = (start_u - u_flat.index_select(0, third)) * out_u + (start_v - v_flat.index_select(0, third)) * out_v
    flip = torch.where(side < 0, -1.0, 1.0)
    out_u, out_v = out_u * flip, out_v * flip
    # Structure of arrays, one row per quantity, so each candidate gathers contiguous rows.
    edge_table = torch.stack(
        [start_u, start_v, along_u, along_v, 1.0 / length_sq, 0.75 * out_u, 0.75 * out_v]
    )  # (7, E)
    image_start = (edge_face_ids // num_faces) * (height * width)
    item, col, row = pixel_pairs(
        torch.minimum(start_u, start_u + along_u) - radius,
        torch.maximum(start_u, start_u + along_u) + radius,
        torch.minimum(start_v, start_v + along_v) - radius,
        torch.maximum(start_v, start_v + along_v) + radius,
        height,
        width,
    )
    start_u, start_v, along_u, along_v, inv_length_sq, beyond_u, beyond_v = edge_table.gather(
        1, item[None].expand(7, -1)
    )
    du = col.to(torch.float32) - start_u
    dv = row.to(torch.float32) - start_v
    t = ((du * along_u + dv * along_v) * inv_length_sq).clamp(0, 1)
    # The centre's offset from the nearest point of the edge.
    off_u = du - t * along_u
    off_v = dv - t * along_v
    distance_sq = off_u * off_u + off_v * off_v
    image_start = image_start.index_select(0, item)
    pixel = image_start + row * width + col
    # A covered pixel only takes an edge whose far side is empty: edges of the silhouette
    # that are hidden inside the silhouette must not soften it. The far side is looked up
    # 0.75 px out from the nearest point of the edge.
    beyond_u = torch.round(col - off_u + beyond_u).to(torch.int64)
    beyond_v = torch.round(row - off_v + beyond_v).to(torch.int64)
    in_image = (beyond_u >= 0) & (beyond_u < width) & (beyond_v >= 0) & (beyond_v < height)
    beyond_pixel = image_start + beyond_v.clamp(0, height - 1) * width + beyond_u.clamp(0, width - 1)
    hidden = covered_image.index_select(0, pixel) & in_image & covered_image.index_select(0, beyond_pixel)
    # Squared distances order like distances; candidates beyond the radius or hidden get the
    # key that never wins.
    keep = (distance_sq < radius * radius) & ~hidden
    key = torch.where(keep, _float_key(distance_sq, item), _NO_KEY)
    nearest = torch.full((num_pixels,), _NO_KEY, dtype=torch.int64, device=device)
    nearest.scatter_reduce_(0, pixel, key, reduce="amin")
    edge_pixel = torch.nonzero(nearest != _NO_KEY).squeeze(1)
    edge = nearest.index_select(0, edge_pixel) & _LOW_BITS
    return edge_pixel, edge_face_ids.index_select(0, edge), edge_slots.index_select(0, edge)
