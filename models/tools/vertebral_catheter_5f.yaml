# A 5 Fr angled ("vertebral" / Berenstein-style) diagnostic catheter, 1.70 mm OD, 1.0 mm
# lumen, 100 cm, with a 40° bend over its distal 15 mm. Polymer, effective E = 0.5 GPa as
# for glidecath_5f.yaml. Used where the catheter's own curve must pick a branch.
name: vertebral_catheter_5f
kind: catheter
outer_diameter_mm: 1.70
inner_diameter_mm: 1.00
length_mm: 1000
travel_mm: 100
material:
  youngs_modulus_GPa: 0.5
  poisson_ratio: 0.45
  density_g_cm3: 1.2
tip_sections:
  - length_mm: 15
    bend_angle_deg: 40
source: "nominal angled 5 Fr catheter; stiffness assumed as for glidecath_5f"
