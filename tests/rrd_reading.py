"""Reading rerun recordings (.rrd) back with rerun's own loader, for the viewer's tests (pytest
puts tests/ on the path through tests/conftest.py)."""

import rerun.chunk


def read_rrd(path):
    """{entity path: {column: [values over the rows of every chunk]}} of a .rrd file, read with rerun."""
    entities = {}
    for chunk in rerun.chunk.RrdReader(path).store().stream():
        columns = entities.setdefault(chunk.entity_path, {})
        for name, values in chunk.to_record_batch().to_pydict().items():
            columns.setdefault(name, []).extend(values)
    return entities


def read_blueprint_views(path):
    """[(view kind, origin, contents query)] of the default layout stored in a .rrd file."""
    reader = rerun.chunk.RrdReader(path)
    (entry,) = reader.blueprints()
    views, queries = {}, {}
    for chunk in reader.store(store=entry).stream():
        columns = chunk.to_record_batch().to_pydict()
        if "ViewBlueprint:space_origin" in columns:
            views[chunk.entity_path] = (columns["ViewBlueprint:class_identifier"][0][0],
                                        columns["ViewBlueprint:space_origin"][0][0])
        if "ViewContents:query" in columns:
            queries[chunk.entity_path.rsplit("/", 1)[0]] = columns["ViewContents:query"][0]
    return [(kind, origin, queries.get(view, [])) for view, (kind, origin) in views.items()]


def assert_every_view_shows_logged_data(path, entities, kinds):
    """The stored layout has views of ``kinds``, each over a subtree that holds logged entities (a
    view whose origin or query matches nothing is an empty panel), and no 3D view draws the camera's
    depth image a second time as rerun's own point cloud (the depth is there as world points)."""
    views = read_blueprint_views(path)
    assert {kind for kind, _, _ in views} == kinds
    for kind, origin, query in views:
        for rule in query or ["$origin/**"]:
            if rule.startswith("- "):
                continue
            target = "/" + rule.removeprefix("+ ").replace("$origin", origin).strip("/")
            subtree = target.endswith("/**")
            target = target.removesuffix("/**")
            assert "*" not in target, (kind, rule)  # rerun matches ** only at a rule's end
            assert any(e == target or (subtree and e.startswith(target + "/")) for e in entities), (kind, rule)
        if kind == "3D":
            assert f"- {origin}/camera/image/depth" in query
