"""A numpy column ray caster: one ray per image column against the home's vertical faces and
cylinders, per-pixel plane casting for floors, ceilings and furniture tops, a depth buffer to
combine them, then per-face light and distance darkening so renders are not flat.

The camera is a pinhole at ``Camera.height_m``; ray directions are ``forward + s * right`` so the
ray parameter is the perpendicular depth (no fish-eye). Heading convention: yaw 0 looks along +x,
yaw 90 along +z; increasing yaw turns clockwise seen from above (y up), and image columns run
from the camera's left to its right, so the view at yaw+30 continues to the right.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from scenepolicy.sim.scene import RASTER_RES, Scene

NEAR = 0.03


@dataclass(frozen=True)
class Camera:
    width: int = 224
    height: int = 224
    hfov_deg: float = 60.0
    height_m: float = 1.3

    @property
    def focal(self) -> float:
        return self.width / 2.0 / math.tan(math.radians(self.hfov_deg) / 2.0)


@dataclass
class RenderOut:
    rgb: np.ndarray  # (H, W, 3) uint8
    obj: np.ndarray  # (H, W) int16 object index per pixel, -1 for walls/floor/ceiling
    center_depth: float  # depth (m) of the centre pixel's surface
    center_room: int  # room in which the centre column's wall hit lies (!= own room: a doorway view)
    wall_depth_min: float  # nearest wall over all columns


class Renderer:
    """Renders views of one compiled scene; reuse it for all views of a home."""

    def __init__(self, scene: Scene, cam: Camera):
        self.sc, self.cam = scene, cam
        W, H, f = cam.width, cam.height, cam.focal
        self.cs = ((np.arange(W) + 0.5 - W / 2) / f).astype(np.float32)  # lateral slope per column
        self.rs = ((np.arange(H) + 0.5 - H / 2) / f).astype(np.float32)  # downward slope per row
        ch, cz = cam.height_m, scene.ceiling - cam.height_m
        with np.errstate(divide="ignore"):
            t = np.where(self.rs > 0, ch / self.rs, cz / -self.rs)
        self.t_fc = np.minimum(t, 1e4).astype(np.float32)
        self.floor_rows = self.rs > 0
        self.n_ceil = int((~self.floor_rows).sum())
        self.fc_light = np.where(self.floor_rows[:, None], np.float32(0.9), np.float32(0.78)) * np.ones((1, W), np.float32)
        lut = scene.r_room.astype(np.int32)
        lut[lut < 0] = scene.room_floor.shape[0] - 1
        self.room_lut = lut

        def table(rows):
            return (rows[:, 0].astype(np.int32), (T / rows[:, 1]).astype(np.float32), (T / rows[:, 2]).astype(np.float32))

        T = scene.T
        assert T & (T - 1) == 0, "texture size must be a power of two"
        self.floor_tab, self.ceil_tab = table(scene.room_floor), table(scene.room_ceil)
        a4 = np.zeros((scene.atlas.shape[0], 4), np.uint8)
        a4[:, :3] = np.clip(scene.atlas * np.asarray(scene.tint, np.float32) + 0.5, 0, 255).astype(np.uint8)
        self.atlas32 = a4.view(np.uint32).reshape(-1)
        e = scene.s_p1 - scene.s_p0
        self.s_e = e
        self.s_len = np.hypot(e[:, 0], e[:, 1]).astype(np.float32)
        self.full_idx = np.nonzero(scene.s_full)[0]
        self.part_idx = np.nonzero(~scene.s_full)[0]
        g = scene.h_geom
        self.h_corners = np.stack([g[:, [0, 1]], g[:, [2, 1]], g[:, [0, 3]], g[:, [2, 3]]], 1)  # (F, 4, 2)
        disk = scene.h_disk
        if disk.any():
            cx, cz_, r = g[disk, 0], g[disk, 1], g[disk, 2]
            self.h_corners[disk] = np.stack(
                [np.stack([cx - r, cz_ - r], -1), np.stack([cx + r, cz_ - r], -1),
                 np.stack([cx - r, cz_ + r], -1), np.stack([cx + r, cz_ + r], -1)], 1)

    def render(self, x: float, z: float, yaw_deg: float) -> RenderOut:
        sc, cam, T = self.sc, self.cam, self.sc.T
        W, H, ch = cam.width, cam.height, cam.height_m
        a = math.radians(yaw_deg)
        fx, fz = math.cos(a), math.sin(a)
        rx, rz = -fz, fx
        dx = (fx + self.cs * rx).astype(np.float32)
        dz = (fz + self.cs * rz).astype(np.float32)
        rs = self.rs

        # ---- vertical faces: intersect every column with the segments facing the camera
        p0, e = sc.s_p0, self.s_e
        w0, w1 = p0[:, 0] - x, p0[:, 1] - z
        facing = (w0 * e[:, 1] - w1 * e[:, 0]) > 0  # camera on the normal side of the face
        ahead = ((w0 * fx + w1 * fz) > 0) | (((sc.s_p1[:, 0] - x) * fx + (sc.s_p1[:, 1] - z) * fz) > 0)
        live = np.nonzero(facing & ahead)[0]
        ew = e[live]
        with np.errstate(divide="ignore", invalid="ignore"):
            denom = dx[:, None] * ew[None, :, 1] - dz[:, None] * ew[None, :, 0]  # d x e; > 0: front face
            t = (w0[live] * ew[:, 1] - w1[live] * ew[:, 0])[None, :] / denom
            us = (w0[live][None, :] * dz[:, None] - w1[live][None, :] * dx[:, None]) / denom
        valid = (denom > 1e-9) & (t > NEAR) & (us >= 0.0) & (us <= 1.0)
        t = np.where(valid, t, np.inf).astype(np.float32)
        cols = np.arange(W)
        full_l = np.nonzero(sc.s_full[live])[0]  # columns of t that are walls
        tw = t[:, full_l]
        jw = np.argmin(tw, axis=1)
        t_wall = tw[cols, jw]
        seg_w = live[full_l[jw]]  # segment index per column
        u_wall = us[cols, full_l[jw]]

        # ---- floor and ceiling (ceiling rows first: rs is increasing)
        tfc = self.t_fc
        nc = self.n_ceil
        ox, oz = sc.r_origin
        nz_, nx_ = sc.r_room.shape
        idx = np.empty((H, W), np.int32)
        for r0, r1, table in ((0, nc, self.ceil_tab), (nc, H, self.floor_tab)):
            if r1 <= r0:
                continue
            tr = tfc[r0:r1, None]
            wx = x + tr * dx[None, :]
            wz = z + tr * dz[None, :]
            ix = np.clip(((wx - ox) * (1.0 / RASTER_RES)).astype(np.int32), 0, nx_ - 1)
            iz = np.clip(((wz - oz) * (1.0 / RASTER_RES)).astype(np.int32), 0, nz_ - 1)
            room = self.room_lut[iz, ix]
            tex, iu, iv = table[0][room], table[1][room], table[2][room]
            u = np.floor(wx * iu).astype(np.int32) & (T - 1)
            v = np.floor(wz * iv).astype(np.int32) & (T - 1)
            idx[r0:r1] = (tex * T + v) * T + u
        depth = np.broadcast_to(tfc[:, None], (H, W)).copy()
        light = self.fc_light.copy()
        obj = np.full((H, W), -1, np.int16)

        # ---- walls cover a pixel exactly when they are nearer than the floor/ceiling point there
        wmask = t_wall[None, :] < tfc[:, None]
        y = ch - rs[:, None] * t_wall[None, :]  # (H, W) height of the wall point seen
        um = u_wall * self.s_len[seg_w] + sc.s_uoff[seg_w]  # (W,)
        tile = sc.s_tile[seg_w]
        wu = (np.floor(um / tile[:, 0] * T).astype(np.int32) & (T - 1))[None, :]
        wv = (T - 1) - (np.floor(y * (T / tile[None, :, 1])).astype(np.int32) & (T - 1))
        wtex = np.broadcast_to(sc.s_tex[seg_w].astype(np.int32)[None, :], (H, W))
        pan = sc.s_panel[seg_w]
        pc = (pan[:, 4] >= 0) & (um >= pan[:, 0]) & (um <= pan[:, 1])
        if pc.any():
            inp = pc[None, :] & (y >= pan[None, :, 2]) & (y <= pan[None, :, 3])
            pu = np.clip(((um - pan[:, 0]) / np.maximum(pan[:, 1] - pan[:, 0], 1e-6) * T).astype(np.int32), 0, T - 1)
            pv = np.clip(((pan[None, :, 3] - y) / np.maximum(pan[None, :, 3] - pan[None, :, 2], 1e-6) * T).astype(np.int32), 0, T - 1)
            wtex = np.where(inp, pan[:, 4].astype(np.int32)[None, :], wtex)
            wu = np.where(inp, pu[None, :], wu)
            wv = np.where(inp, pv, wv)
        idx = np.where(wmask, (wtex * T + wv) * T + wu, idx)
        depth = np.where(wmask, t_wall[None, :], depth)
        ao = 0.78 + 0.22 * np.clip(np.minimum(y, sc.ceiling - y) * (1 / 0.35), 0.0, 1.0)
        light = np.where(wmask, sc.s_light[seg_w][None, :] * ao, light)

        # ---- furniture faces (and lintels), nearer than the wall in some column
        part_l = np.nonzero(~sc.s_full[live])[0]
        cand = part_l[(t[:, part_l] < t_wall[:, None]).any(axis=0)]
        for li in cand:
            si = live[li]
            cs_ = np.nonzero(t[:, li] < t_wall)[0]
            tc = t[cs_, li]
            y0, y1 = sc.s_y[si]
            lo, hi = (ch - y1) / tc, (ch - y0) / tc
            r0 = int(np.searchsorted(rs, lo.min()))
            r1 = int(np.searchsorted(rs, hi.max(), side="right"))
            if r0 >= r1:
                continue
            rsub = rs[r0:r1, None]
            m = (rsub >= lo[None, :]) & (rsub <= hi[None, :]) & (tc[None, :] < depth[r0:r1, cs_])
            ri, ci = np.nonzero(m)
            if ri.size == 0:
                continue
            rr, cc, tt = ri + r0, cs_[ci], tc[ci]
            y = ch - rs[rr] * tt
            uf = us[cc, li]
            tu = sc.s_tile[si, 0]
            if tu > 0:
                fu = np.floor((uf * self.s_len[si] + sc.s_uoff[si]) / tu * T).astype(np.int64) % T
            else:
                fu = np.clip((uf * T).astype(np.int64), 0, T - 1)
            fv = np.clip(((y1 - y) / (y1 - y0) * T).astype(np.int64), 0, T - 1)
            idx[rr, cc] = (sc.s_tex[si] * T + fv) * T + fu
            depth[rr, cc] = tt
            light[rr, cc] = sc.s_light[si]
            obj[rr, cc] = sc.s_obj[si]

        # ---- cylinders
        if len(sc.c_geom):
            g = sc.c_geom
            o0, o1 = x - g[:, 0], z - g[:, 1]
            aa = (dx * dx + dz * dz)[:, None]
            bb = 2.0 * (dx[:, None] * o0[None, :] + dz[:, None] * o1[None, :])
            c0 = (o0 * o0 + o1 * o1 - g[:, 2] ** 2)[None, :]
            disc = bb * bb - 4.0 * aa * c0
            with np.errstate(invalid="ignore"):
                tcy = (-bb - np.sqrt(disc)) / (2.0 * aa)
            tcy = np.where((disc > 0) & (tcy > NEAR) & (c0 > 0), tcy, np.inf).astype(np.float32)
            for ki in np.nonzero((tcy < t_wall[:, None]).any(axis=0))[0]:
                cs_ = np.nonzero(tcy[:, ki] < t_wall)[0]
                tc = tcy[cs_, ki]
                cx, cz_, r, y0, y1 = g[ki]
                lo, hi = (ch - y1) / tc, (ch - y0) / tc
                r0 = int(np.searchsorted(rs, lo.min()))
                r1 = int(np.searchsorted(rs, hi.max(), side="right"))
                if r0 >= r1:
                    continue
                rsub = rs[r0:r1, None]
                m = (rsub >= lo[None, :]) & (rsub <= hi[None, :]) & (tc[None, :] < depth[r0:r1, cs_])
                ri, ci = np.nonzero(m)
                if ri.size == 0:
                    continue
                rr, cc, tt = ri + r0, cs_[ci], tc[ci]
                hx, hz = x + tt * dx[cc] - cx, z + tt * dz[cc] - cz_
                ang = np.arctan2(hz, hx)
                fu = np.clip(((ang / (2 * np.pi) + 0.5) * T).astype(np.int64), 0, T - 1)
                y = ch - rs[rr] * tt
                fv = np.clip(((y1 - y) / (y1 - y0) * T).astype(np.int64), 0, T - 1)
                nx, nz = hx / r, hz / r
                inv = 1.0 / np.sqrt(dx[cc] ** 2 + dz[cc] ** 2)
                facing = -(nx * dx[cc] + nz * dz[cc]) * inv
                lt = (0.7 + 0.3 * (nx * sc.light_dir[0] + nz * sc.light_dir[1])) * (0.7 + 0.3 * facing)
                idx[rr, cc] = (sc.c_tex[ki] * T + fv) * T + fu
                depth[rr, cc] = tt
                light[rr, cc] = lt
                obj[rr, cc] = sc.c_obj[ki]

        # ---- horizontal faces: tops below the camera, bottoms above it
        if len(sc.h_geom):
            rel = self.h_corners - np.array([x, z], np.float32)
            dep = rel[..., 0] * fx + rel[..., 1] * fz  # (F, 4)
            lat = rel[..., 0] * rx + rel[..., 1] * rz
            dmax = dep.max(1)
            dmin = dep.min(1)
            k_all = ch - sc.h_geom[:, 4]
            dn_all = np.maximum(dmin, NEAR)
            with np.errstate(divide="ignore", invalid="ignore"):
                front = dep > NEAR
                sl = lat / np.where(front, dep, 1.0)
                s_lo = np.where(dmin > NEAR, np.where(front, sl, np.inf).min(1), -np.inf)
                s_hi = np.where(dmin > NEAR, np.where(front, sl, -np.inf).max(1), np.inf)
                q_near, q_far = k_all / dn_all, k_all / dmax
            c0s = np.searchsorted(self.cs, s_lo)
            c1s = np.searchsorted(self.cs, s_hi, side="right")
            lo_s = np.where(k_all > 0, q_far, q_near)
            hi_s = np.where(k_all > 0, q_near, q_far)
            r0s = np.searchsorted(rs, lo_s)
            r1s = np.searchsorted(rs, hi_s, side="right")
            ok = (dmax > NEAR) & (np.abs(k_all) > 1e-4) & (dn_all < t_wall.max()) & (c0s < c1s) & (r0s < r1s)
            for fi in np.nonzero(ok)[0]:
                k = float(k_all[fi])
                dn = float(dn_all[fi])
                r0, r1, c0_, c1_ = int(r0s[fi]), int(r1s[fi]), int(c0s[fi]), int(c1s[fi])
                if t_wall[c0_:c1_].max() <= dn:
                    continue
                tr = (k / rs[r0:r1])[:, None]
                px = x + tr * dx[None, c0_:c1_]
                pz = z + tr * dz[None, c0_:c1_]
                gx0, gz0, gx1, gz1, _ = sc.h_geom[fi]
                if sc.h_disk[fi]:
                    inside = (px - gx0) ** 2 + (pz - gz0) ** 2 <= gx1 * gx1
                    bx0, bz0, bx1, bz1 = gx0 - gx1, gz0 - gx1, gx0 + gx1, gz0 + gx1
                else:
                    inside = (px >= gx0) & (px <= gx1) & (pz >= gz0) & (pz <= gz1)
                    bx0, bz0, bx1, bz1 = gx0, gz0, gx1, gz1
                m = inside & (tr < depth[r0:r1, c0_:c1_])
                ri, ci = np.nonzero(m)
                if ri.size == 0:
                    continue
                fu = np.clip(((px[ri, ci] - bx0) / (bx1 - bx0) * T).astype(np.int64), 0, T - 1)
                fv = np.clip(((pz[ri, ci] - bz0) / (bz1 - bz0) * T).astype(np.int64), 0, T - 1)
                rr, cc = ri + r0, ci + c0_
                idx[rr, cc] = (sc.h_tex[fi] * T + fv) * T + fu
                depth[rr, cc] = tr[ri, 0]
                light[rr, cc] = 1.0 if k > 0 else 0.62
                obj[rr, cc] = sc.h_obj[fi]

        # ---- shade: per-face light, distance darkening, the home's light colour
        col = self.atlas32[idx].view(np.uint8).reshape(H, W, 4)[..., :3]
        shade = light * (0.45 + 0.55 * np.exp(depth * np.float32(-1.0 / sc.fog)))
        rgb = (col * shade[..., None]).astype(np.uint8)  # atlas is pre-tinted, shade <= 1

        mid = W // 2
        ox, oz = sc.r_origin
        hx, hz = x + (t_wall[mid] - 0.08) * dx[mid], z + (t_wall[mid] - 0.08) * dz[mid]
        ix_, iz_ = int((hx - ox) / RASTER_RES), int((hz - oz) / RASTER_RES)
        croom = int(sc.r_room[min(max(iz_, 0), nz_ - 1), min(max(ix_, 0), nx_ - 1)])
        return RenderOut(rgb=rgb, obj=obj, center_depth=float(depth[H // 2, mid]), center_room=croom,
                         wall_depth_min=float(t_wall.min()))


def bounding_boxes(obj: np.ndarray, min_frac: float = 0.004) -> list[list[int]]:
    """AVD-style boxes ``[xmin, ymin, xmax, ymax, instance_id, difficulty]`` of the objects seen,
    instance_id = object index + 1, difficulty 0; objects under ``min_frac`` of the image are left out."""
    out = []
    ids, counts = np.unique(obj[obj >= 0], return_counts=True)
    n = obj.size
    for i, c in zip(ids.tolist(), counts.tolist()):
        if c < min_frac * n:
            continue
        rows = np.nonzero((obj == i).any(1))[0]
        cols = np.nonzero((obj == i).any(0))[0]
        out.append([int(cols[0]), int(rows[0]), int(cols[-1]), int(rows[-1]), int(i) + 1, 0])
    return out
