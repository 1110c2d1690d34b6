"""``magjax render`` and ``magjax export``: a motion npz as video, still or BVH."""

from __future__ import annotations

from magjax.core.conventions import FPS


def cmd_render(args, overrides) -> int:
    """``magjax render``: a video (or one still) of a motion."""
    from magjax.output.render import render, still

    if args.still is not None:
        path = still(args.motion, args.out, t=args.still, compare=args.compare, smplx_model=args.smplx_model, size=args.size)
        print(f"{path}: the frame at {args.still:.2f} s")
        return 0
    out = render(args.motion, args.out, audio=args.audio, compare=args.compare, smplx_model=args.smplx_model, size=args.size,
                 max_seconds=args.seconds)
    print(f"{out['path']}: {out['frames']} frames ({out['seconds']:.1f} s){', with audio' if out['audio'] else ''}")
    return 0


def cmd_export(args, overrides) -> int:
    """``magjax export``: a motion as BVH or glTF binary, on the built-in skeleton, the SMPL-X mesh or an avatar."""
    from magjax.core.errors import MagjaxError

    suffix = {"bvh": ".bvh", "glb": ".glb"}[args.format]
    if not args.out.endswith(suffix):
        raise MagjaxError(f"--out {args.out}: --format {args.format} writes a {suffix} file; give --out ending in {suffix}")
    if args.avatar and args.format != "glb":
        raise MagjaxError("--avatar: the avatar is written as a glTF binary; add --format glb")
    if args.keep_clips and not args.avatar:
        raise MagjaxError("--keep-clips: keeps an avatar's own animations; add --avatar FILE (or drop --keep-clips)")
    if args.format == "glb":
        from magjax.output.gltf import export_glb

        if args.scale != 1.0:
            raise MagjaxError("--scale: glTF's unit is the metre; --scale is for BVH only (drop it)")
        if args.avatar:
            from magjax.output.avatar import read_bone_map
            from magjax.output.gltf import export_avatar_glb

            bone_map = read_bone_map(args.bone_map) if args.bone_map else None
            head = None
            if args.smplx_model:
                from magjax.web.face_mesh import head_mesh

                head = head_mesh(args.smplx_model)
            out = export_avatar_glb(args.motion, args.avatar, args.out, smplx_model=args.smplx_model, bone_map=bone_map, head=head,
                                    keep_clips=args.keep_clips)
            print(f"{out['path']}: {args.avatar} ({out['kind']}, {out['bones']} human bones) moving, {out['frames']} frames at "
                  f"{FPS} fps, steps x{out['scale']:.2f}")
            return 0
        out = export_glb(args.motion, args.out, smplx_model=args.smplx_model)
        mesh = f"the SMPL-X mesh ({out['vertices']} vertices)" if args.smplx_model else "a bone figure"
        print(f"{out['path']}: glTF binary, {out['joints']} joints skinning {mesh}, {out['frames']} frames at {FPS} fps")
        return 0
    from magjax.output.export import export_bvh

    out = export_bvh(args.motion, args.out, smplx_model=args.smplx_model, scale=args.scale)
    print(f"{out['path']}: BVH, {out['joints']} joints, {out['frames']} frames at {FPS} fps")
    return 0


def register(sub) -> None:
    """Add the ``render and export`` subcommands and their flags to the CLI's subparsers ``sub``."""
    p = sub.add_parser("render", help="a video (front and side views) of a motion npz, with its audio",
                       description="Draw the motion from the front and the side, as its forward-kinematics skeleton (the built-in "
                       "one) or, with --smplx-model, as the shaded SMPL-X mesh, and encode an H.264 mp4 with the audio muxed "
                       "in (ffmpeg from the imageio-ffmpeg wheel); an output ending in .gif (or no ffmpeg) writes an animated "
                       "GIF without sound.")
    p.add_argument("motion", help="BEAT2-format npz (e.g. from magjax generate)")
    p.add_argument("--audio", help="wav to mux in (cut to the motion's length)")
    p.add_argument("--compare", help="a second npz (e.g. ground truth) drawn side by side")
    p.add_argument("--smplx-model", help="SMPL-X model .npz: the body drawn as its shaded mesh (default: the built-in skeleton)")
    p.add_argument("--size", type=int, default=360, help="pixels per panel (default 360)")
    p.add_argument("--seconds", type=float, help="render only the first N seconds")
    p.add_argument("--still", type=float, metavar="T", help="write only the frame at T seconds as a PNG (--out x.png)")
    p.add_argument("--out", required=True, help="output .mp4 (or .gif)")
    p.set_defaults(func=cmd_render)

    p = sub.add_parser("export", help="export a motion npz for other tools (BVH, glTF binary for Blender, game engines, three.js)",
                       description="Write the 55-joint SMPL-X skeleton and the motion as BVH (ZXY Euler degrees, Y up, metres x "
                       "--scale) or as a glTF binary (--format glb: a skinned armature with the motion as a glTF animation, "
                       "30 fps, metres, Y up; with --smplx-model the SMPL-X mesh skinned, and the expressions as morph-target "
                       "weights, else a bone figure). The npz itself already loads in the SMPL-X Blender add-on and "
                       "PantoMatrix's tools.")
    p.add_argument("motion", help="BEAT2-format npz")
    p.add_argument("--format", choices=("bvh", "glb"), default="bvh", help="output format (default bvh)")
    p.add_argument("--smplx-model", help="SMPL-X model .npz: the rest offsets (and for glb the mesh); default built-in skeleton")
    p.add_argument("--avatar", help="with --format glb: a humanoid .vrm (0.x or 1.0), .glb or .gltf (Mixamo bone names; a .gltf's files "
                                    "are read from its own folder only) to move: "
                   "the motion retargeted onto it (rest pose, bone lengths and roll handled; feet on the ground), written "
                   "as that avatar with the motion as its first animation (what viewers play)")
    p.add_argument("--keep-clips", action="store_true", help="with --avatar: keep the character's own animations (e.g. "
                   "Mixamo's T-pose clip), named as they were, after the generated one (default: the generated one only)")
    p.add_argument("--bone-map", metavar="JSON", help="with --avatar, a glTF humanoid named otherwise: a JSON object {human bone "
                   "(VRM 1.0's names: hips, spine, leftUpperArm, ...): node name}")
    p.add_argument("--scale", type=float, default=1.0, help="BVH length unit: 1 = metres, 100 = centimetres")
    p.add_argument("--out", required=True, help="output .bvh or .glb")
    p.set_defaults(func=cmd_export)
