"""A solved result in the formats other tools open (issue 31): one module per kind of file.

    maps.py    normal.exr, normal_alpha.png, albedo_linear.png, albedo.exr, depth.exr,
               depth.tif, depth.png
    mesh.py    mesh.glb, mesh.obj (+ .mtl + texture), mesh.stl (a closed solid)
    rti.py     rti/led-NN.jpg + rti/lights.lp, and the PTM (ptm.py)
    convert.py which formats exist, what each is for, and the one call that writes them
    output.py  the one place files are written (never over a file this did not write)
"""
