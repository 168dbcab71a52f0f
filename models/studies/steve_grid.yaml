# The default study grid in the stEVE tree's own frame (its OBJ's coordinates, which
# `drake-cath anatomy prepare` keeps): its x runs along the body (x≈0 groin, x≈-600 head), +y is the patient's left (the left
# common carotid lies at y≈21-23 mm, the right at y≈-4-0 mm; the subclavians spread along y)
# and so +z = x × y is anterior (the descending aorta, posterior, lies at lower z than the
# arch). So the coronal plane is x-y: +a = +y (left), +b = -x (superior), n = a × b = +z.
#   drake-cath anatomy prepare vessel_architecture_collision.obj --out steve.yaml
#   (a scenario S naming `anatomy: steve.yaml`, like tests/data/lcca_steve.yaml)
#   drake-cath plan --scenario S --out plan/
#   drake-cath study --scenario S --plan plan/plan.json \
#       --grid models/studies/steve_grid.yaml --out study/
frame:
  lateral: [0.0, 1.0, 0.0]
  axial: [-1.0, 0.0, 0.0]
  center: start
