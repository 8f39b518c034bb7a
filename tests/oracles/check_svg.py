"""Parses every SVG named on stdin ({"files": [...]}) with the standard XML parser and reports
each document's root tag and the number of path/polyline elements."""
import json
import sys
import xml.etree.ElementTree as ET

req = json.load(sys.stdin)
out = []
for f in req["files"]:
    root = ET.parse(f).getroot()
    curves = sum(1 for e in root.iter() if e.tag.endswith("path") or e.tag.endswith("polyline"))
    out.append({"file": f, "root": root.tag, "curves": curves})
json.dump({"results": out}, sys.stdout)
