# Sphere model of 'panda', fitted by torchplan spherize (torchplan.robot.fit_spheres)
# from the collision geometry of panda.urdf.
# Conservative: every point of each link's collision surface lies within 1 mm of its spheres (certified bound, not sampled).
# offset 0.03 m, offset_fraction 0.2, spheres 59.
# Source meshes: the MotionBenchMaker Panda's collision meshes (Apache-2.0, as redistributed by the VAMP project); only these fitted spheres ship, no mesh data.
collision_spheres:
  panda_link0:
    - center: [-0.011897, -0.001522, 0.076910]
      radius: 0.093410
    - center: [-0.078966, -0.001732, 0.047143]
      radius: 0.053327
    - center: [-0.043122, -0.063289, 0.022387]
      radius: 0.041004
    - center: [-0.034952, 0.030631, 0.043158]
      radius: 0.051650
    - center: [-0.102797, 0.033789, 0.027362]
      radius: 0.055507
    - center: [0.011784, 0.001567, 0.018204]
      radius: 0.067008
    - center: [-0.131953, -0.019504, 0.015259]
      radius: 0.033334
    - center: [-0.002590, -0.053954, 0.014252]
      radius: 0.045057
    - center: [-0.054315, 0.065582, 0.010810]
      radius: 0.031508
    - center: [-0.005758, 0.043584, 0.011820]
      radius: 0.054132
    - center: [-0.092101, -0.044758, 0.029687]
      radius: 0.051864
    - center: [-0.129182, -0.049948, 0.008290]
      radius: 0.022049
    - center: [-0.135013, 0.020964, 0.009416]
      radius: 0.028333
    - center: [0.035972, -0.041667, 0.006564]
      radius: 0.021393
  panda_link1:
    - center: [0.000122, -0.049861, -0.011700]
      radius: 0.084456
    - center: [0.000597, -0.014720, -0.119836]
      radius: 0.069187
    - center: [-0.000443, -0.028822, -0.073902]
      radius: 0.075205
    - center: [0.000037, -0.000720, -0.157975]
      radius: 0.066862
  panda_link2:
    - center: [-0.000619, -0.009670, 0.050155]
      radius: 0.083045
    - center: [0.000236, -0.119252, 0.015782]
      radius: 0.069893
    - center: [0.000313, -0.069981, 0.029902]
      radius: 0.076100
    - center: [0.000171, -0.159041, 0.000757]
      radius: 0.067368
  panda_link3:
    - center: [0.051521, 0.026404, -0.031320]
      radius: 0.075531
    - center: [0.006017, 0.003223, -0.076740]
      radius: 0.077629
    - center: [0.081630, 0.041898, -0.001217]
      radius: 0.071872
  panda_link4:
    - center: [-0.029253, 0.030567, 0.027420]
      radius: 0.074312
    - center: [-0.081379, 0.083141, 0.000783]
      radius: 0.071073
    - center: [-0.001907, 0.001543, 0.041956]
      radius: 0.072359
    - center: [-0.058676, 0.060009, 0.012971]
      radius: 0.071587
  panda_link5:
    - center: [-0.000900, 0.014632, -0.190695]
      radius: 0.073399
    - center: [0.000921, 0.062730, -0.007354]
      radius: 0.074152
    - center: [0.000811, 0.037780, -0.114804]
      radius: 0.076195
    - center: [0.000011, 0.000199, -0.226857]
      radius: 0.065976
    - center: [-0.000628, 0.051590, -0.057435]
      radius: 0.072232
    - center: [-0.000833, 0.047075, -0.167468]
      radius: 0.053024
  panda_link6:
    - center: [0.074491, 0.030646, 0.001486]
      radius: 0.060469
    - center: [-0.000555, -0.000146, 0.010414]
      radius: 0.051664
    - center: [0.086291, -0.019091, 0.000730]
      radius: 0.057533
    - center: [-0.002146, 0.006745, 0.003789]
      radius: 0.047640
    - center: [-0.001340, -0.009233, 0.004037]
      radius: 0.045625
    - center: [-0.015198, -0.002970, 0.000155]
      radius: 0.039581
    - center: [0.022306, 0.003138, 0.012495]
      radius: 0.054251
    - center: [0.024703, 0.028063, 0.005488]
      radius: 0.033296
  panda_link7:
    - center: [0.002980, 0.000393, 0.075132]
      radius: 0.049045
    - center: [0.021980, 0.022346, 0.078110]
      radius: 0.046009
    - center: [0.044775, 0.044711, 0.084564]
      radius: 0.038132
    - center: [-0.004213, -0.001628, 0.075665]
      radius: 0.052330
  panda_hand:
    - center: [0.002577, -0.014647, 0.001408]
      radius: 0.045611
    - center: [-0.000303, 0.059470, 0.030467]
      radius: 0.051792
    - center: [-0.000239, -0.066120, 0.036220]
      radius: 0.043381
    - center: [0.000205, -0.006904, 0.048735]
      radius: 0.039309
    - center: [0.000247, -0.072100, 0.002005]
      radius: 0.034879
    - center: [-0.000618, 0.028062, 0.014906]
      radius: 0.036499
  panda_leftfinger:
    - center: [-0.000317, 0.013525, 0.021716]
      radius: 0.016595
    - center: [0.000165, 0.007638, 0.040009]
      radius: 0.016727
    - center: [0.000049, 0.014445, 0.007777]
      radius: 0.017586
  panda_rightfinger:
    - center: [0.000138, -0.013106, 0.021479]
      radius: 0.016757
    - center: [-0.000136, -0.008360, 0.040732]
      radius: 0.016495
    - center: [-0.000004, -0.014450, 0.007170]
      radius: 0.017320
