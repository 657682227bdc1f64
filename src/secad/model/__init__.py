"""The SECAD-Net network: encoder, extrusion-box head, sketch heads, extrusion SDF and union."""
