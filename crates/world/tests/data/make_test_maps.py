#!/usr/bin/env python3
"""Writes the hand-made test maps of the loader (geometry kinds CARLA's towns do not use).

curves.xodr  line - spiral - arc - spiral - line, a cubic lane offset, two lane sections
             where a third right lane opens with a cubic width, sidewalks, two lanes a side
poly.xodr    paramPoly3 (arcLength and normalized) and poly3 roads joined end to start
loop.xodr    a one-way ring of four arcs, one of them drawn backwards (contactPoint end)
Run: python3 make_test_maps.py OUTDIR; then shared/tools/carla_oracle.py on each file.
"""
import math, sys

def head(name):
    return f'<?xml version="1.0" encoding="UTF-8"?>\n<OpenDRIVE>\n  <header revMajor="1" revMinor="6" name="{name}" version="1"/>\n'

def lane(i, typ, width, mark="solid", pred=None, succ=None, extra=""):
    link = ""
    if pred is not None or succ is not None:
        link = "<link>" + (f'<predecessor id="{pred}"/>' if pred is not None else "") + (f'<successor id="{succ}"/>' if succ is not None else "") + "</link>"
    w = width if isinstance(width, str) else f'<width sOffset="0" a="{width}" b="0" c="0" d="0"/>'
    return f'<lane id="{i}" type="{typ}" level="false">{link}{w}<roadMark sOffset="0" type="{mark}" color="white" width="0.15" laneChange="none"/>{extra}</lane>\n'

def center(mark="broken"):
    return f'<center><lane id="0" type="none" level="false"><roadMark sOffset="0" type="{mark}" color="white" width="0.15" laneChange="both"/></lane></center>\n'

def road(rid, length, geoms, lanes, link="", junction=-1, offsets=""):
    return (f'  <road name="r{rid}" length="{length!r}" id="{rid}" junction="{junction}">\n    <link>{link}</link>\n'
            f'    <planView>\n{geoms}    </planView>\n    <lanes>\n{offsets}{lanes}    </lanes>\n  </road>\n')

def geom(s, x, y, h, l, shape):
    return f'      <geometry s="{s!r}" x="{x!r}" y="{y!r}" hdg="{h!r}" length="{l!r}">{shape}</geometry>\n'

def curves():
    k = 0.04
    parts = [("line", 20.0, None), ("spiral", 30.0, (0.0, k)), ("arc", 20.0, k), ("spiral", 30.0, (k, 0.0)), ("line", 30.0, None)]
    # Integrate the reference line to place each geometry.
    x = y = h = s = 0.0
    g = ""
    for kind, l, p in parts:
        if kind == "line":
            g += geom(s, x, y, h, l, "<line/>")
            x += l * math.cos(h); y += l * math.sin(h)
        elif kind == "arc":
            g += geom(s, x, y, h, l, f'<arc curvature="{p!r}"/>')
            x += (math.sin(h + p * l) - math.sin(h)) / p; y += (math.cos(h) - math.cos(h + p * l)) / p; h += p * l
        else:
            k0, k1 = p
            g += geom(s, x, y, h, l, f'<spiral curvStart="{k0!r}" curvEnd="{k1!r}"/>')
            n = 20000; c = (k1 - k0) / l
            for i in range(n):
                t = (i + 0.5) * l / n
                hh = h + k0 * t + 0.5 * c * t * t
                x += math.cos(hh) * l / n; y += math.sin(hh) * l / n
            h += k0 * l + 0.5 * c * l * l
        s += l
    total = s
    # Lane offset eases from 0 to 0.5 m over the first 50 m, then stays.
    off = '      <laneOffset s="0" a="0" b="0" c="%r" d="%r"/>\n      <laneOffset s="50" a="0.5" b="0" c="0" d="0"/>\n' % (3 * 0.5 / 50**2, -2 * 0.5 / 50**3)
    open_w = '<width sOffset="0" a="0" b="0" c="%r" d="%r"/><width sOffset="20" a="3.5" b="0" c="0" d="0"/>' % (3 * 3.5 / 400, -2 * 3.5 / 8000)
    sec0 = ('      <laneSection s="0">\n<left>\n' + lane(3, "sidewalk", 2.0, "curb") + lane(2, "driving", 3.5, "solid", succ=2) + lane(1, "driving", 3.5, "broken", succ=1)
            + '</left>\n' + center("solid solid") + '<right>\n' + lane(-1, "driving", 3.5, "broken", succ=-1) + lane(-2, "driving", 3.25, "solid", succ=-2)
            + lane(-3, "sidewalk", 2.0, "curb", succ=-4) + '</right>\n      </laneSection>\n')
    sec1 = ('      <laneSection s="70">\n<left>\n' + lane(3, "sidewalk", 2.0, "curb") + lane(2, "driving", 3.5, "solid", pred=2) + lane(1, "driving", 3.5, "broken", pred=1)
            + '</left>\n' + center("solid solid") + '<right>\n' + lane(-1, "driving", 3.5, "broken", pred=-1) + lane(-2, "driving", 3.25, "broken", pred=-2)
            + lane(-3, "driving", open_w, "solid") + lane(-4, "sidewalk", 2.0, "curb", pred=-3) + '</right>\n      </laneSection>\n')
    return head("curves") + road(1, total, g, sec0 + sec1, offsets=off) + "</OpenDRIVE>\n"

def arclen(du, dv, a, b, n=20000):
    return sum(math.hypot(du(a + (i + 0.5) * (b - a) / n), dv(a + (i + 0.5) * (b - a) / n)) for i in range(n)) * (b - a) / n

def poly():
    lanes = lambda: ('      <laneSection s="0">\n<left>\n' + lane(2, "driving", 3.5, "solid") + lane(1, "driving", 3.5, "broken", pred=1, succ=1) + '</left>\n'
                     + center() + '<right>\n' + lane(-1, "driving", 3.5, "broken", pred=-1, succ=-1) + lane(-2, "driving", 3.5, "solid") + '</right>\n      </laneSection>\n')
    out = head("poly")
    # Road 1: paramPoly3, pRange arcLength, a gentle S (u' = 1, so p is near arc length).
    u1 = [0.0, 1.0, 0.0, 0.0]; v1 = [0.0, 0.0, 0.004, -0.00008]
    L1 = 40.0
    p = L1
    x1 = u1[0] + u1[1] * p + u1[2] * p * p + u1[3] * p**3; y1 = v1[0] + v1[1] * p + v1[2] * p * p + v1[3] * p**3
    # CARLA reads s as true arc length; declare the length as the curve's true arc length.
    L1 = arclen(lambda q: 1.0, lambda q: 2 * v1[2] * q + 3 * v1[3] * q * q, 0, p)
    h1 = math.atan2(2 * v1[2] * p + 3 * v1[3] * p * p, 1.0)
    shape1 = '<paramPoly3 aU="%r" bU="%r" cU="%r" dU="%r" aV="%r" bV="%r" cV="%r" dV="%r" pRange="arcLength"/>' % tuple(u1 + v1)
    out += road(1, L1, geom(0.0, 0.0, 0.0, 0.0, L1, shape1), lanes(), link='<successor elementType="road" elementId="2" contactPoint="start"/>')
    # Road 2: paramPoly3 normalized, a Bezier-like bend.
    u2 = [0.0, 30.0, 5.0, -5.0]; v2 = [0.0, 0.0, 12.0, -6.0]
    du = lambda q: u2[1] + 2 * u2[2] * q + 3 * u2[3] * q * q; dv = lambda q: v2[1] + 2 * v2[2] * q + 3 * v2[3] * q * q
    L2 = arclen(du, dv, 0, 1)
    shape2 = '<paramPoly3 aU="%r" bU="%r" cU="%r" dU="%r" aV="%r" bV="%r" cV="%r" dV="%r" pRange="normalized"/>' % tuple(u2 + v2)
    out += road(2, L2, geom(0.0, x1, y1, h1, L2, shape2), lanes(), link='<predecessor elementType="road" elementId="1" contactPoint="end"/><successor elementType="road" elementId="3" contactPoint="start"/>')
    ue = sum(u2); ve = sum(v2)
    h2 = h1 + math.atan2(dv(1), du(1))
    x2 = x1 + math.cos(h1) * ue - math.sin(h1) * ve; y2 = y1 + math.sin(h1) * ue + math.cos(h1) * ve
    # Road 3: poly3 over u in [0, 40].
    a, b, c, d = 0.0, 0.0, -0.006, 0.0001
    L3 = arclen(lambda q: 1.0, lambda q: b + 2 * c * q + 3 * d * q * q, 0, 40.0)
    shape3 = '<poly3 a="%r" b="%r" c="%r" d="%r"/>' % (a, b, c, d)
    out += road(3, L3, geom(0.0, x2, y2, h2, L3, shape3), lanes(), link='<predecessor elementType="road" elementId="2" contactPoint="end"/>')
    return out + "</OpenDRIVE>\n"

def loop():
    R = 30.0; q = R * math.pi / 2
    out = head("loop")
    # Lanes of the ring link to lanes -1/-2 of the forward roads and to 1/2 of road 4.
    ring = lambda i: ('      <laneSection s="0">\n' + center() + '<right>\n' + lane(-1, "driving", 3.5, "broken", pred=1 if i == 0 else -1, succ=1 if i == 2 else -1)
                    + lane(-2, "driving", 3.5, "solid", pred=2 if i == 0 else -2, succ=2 if i == 2 else -2)
                    + lane(-3, "sidewalk", 2.0, "curb") + '</right>\n      </laneSection>\n')
    back = ('      <laneSection s="0">\n<left>\n' + lane(3, "sidewalk", 2.0, "curb") + lane(2, "driving", 3.5, "solid", pred=-2, succ=-2) + lane(1, "driving", 3.5, "broken", pred=-1, succ=-1)
            + '</left>\n' + center() + '      </laneSection>\n')
    # Counter-clockwise circle of radius R around the origin, roads 1, 2, 3 forwards; road 4
    # covers the last quarter drawn clockwise (from the start of road 1 back to the end of road 3).
    for i in range(3):
        a0 = i * math.pi / 2
        x, y, h = R * math.cos(a0), R * math.sin(a0), a0 + math.pi / 2
        pred = i if i > 0 else 4; succ = i + 2 if i < 2 else 4
        pc = "end" if i > 0 else "start"; sc = "start" if i < 2 else "end"
        link = f'<predecessor elementType="road" elementId="{pred}" contactPoint="{pc}"/><successor elementType="road" elementId="{succ}" contactPoint="{sc}"/>'
        out += road(i + 1, q, geom(0.0, x, y, h, q, f'<arc curvature="{1 / R!r}"/>'), ring(i), link=link)
    # Road 4: from angle 0 (start of road 1) clockwise to angle 3pi/2 (end of road 3).
    link = '<predecessor elementType="road" elementId="1" contactPoint="start"/><successor elementType="road" elementId="3" contactPoint="end"/>'
    out += road(4, q, geom(0.0, R, 0.0, -math.pi / 2, q, f'<arc curvature="{-1 / R!r}"/>'), back, link=link)
    return out + "</OpenDRIVE>\n"

if __name__ == "__main__":
    d = sys.argv[1] if len(sys.argv) > 1 else "."
    for name, fn in [("curves", curves), ("poly", poly), ("loop", loop)]:
        open(f"{d}/{name}.xodr", "w").write(fn())
        print(f"{d}/{name}.xodr")
