# Hot reload of lpnnd probe files in the Godot 4 editor.
#
# Add a Node3D with this script under your LightmapGI, set `probe_file` to the
# `<level>.probes.json` that `lpnnd --watch` writes next to the level (a res:// path), and keep
# the scene open: whenever the daemon replaces the file (it renames a complete file into place,
# so the editor never reads half of one), this node's LightmapProbe children are replaced by one
# per probe. LightmapGI then bakes its light at exactly those points (Bake Lightmaps).
#
# Godot's LightmapGI computes and stores the probes' SH itself when it bakes; it has no public API
# to set them, so this script sets positions only. The probe file's SH (27 floats per probe,
# incident radiance in the real orthonormal L2 basis, see the file's `sh_basis`) is there for
# engines and tools that can take it.
#
# Positions are glTF world space in scene units; Godot, like glTF, is right-handed with +Y up and
# its glTF importer keeps the axes, so they are used as they are (scaled by `unit_scale` if the
# level was imported with a root scale).
@tool
extends Node3D

## The probe file to follow (res:// or an absolute path).
@export_file("*.json") var probe_file: String = ""
## Multiplies positions, for a level imported with a root scale.
@export var unit_scale: float = 1.0
## How often the file's modification time is checked, seconds.
@export var poll_interval: float = 0.5

var _last_modified: int = -1
var _since_poll: float = 0.0


func _process(delta: float) -> void:
	if not Engine.is_editor_hint() or probe_file.is_empty():
		return
	_since_poll += delta
	if _since_poll < poll_interval:
		return
	_since_poll = 0.0
	if not FileAccess.file_exists(probe_file):
		return
	var modified := FileAccess.get_modified_time(probe_file)
	if modified == _last_modified:
		return
	_last_modified = modified
	_reload()


func _reload() -> void:
	var data = JSON.parse_string(FileAccess.get_file_as_string(probe_file))
	if typeof(data) != TYPE_DICTIONARY or data.get("format") != "lpnn-probes" or int(data.get("version", 0)) != 1:
		push_error("lpnnd: %s is not an lpnn-probes version 1 file" % probe_file)
		return
	for child in get_children():
		if child is LightmapProbe:
			remove_child(child)
			child.queue_free()
	var owner_node: Node = get_tree().edited_scene_root if get_tree() else null
	for probe in data["probes"]:
		var p: Array = probe["position"]
		var node := LightmapProbe.new()
		add_child(node)
		node.global_position = Vector3(p[0], p[1], p[2]) * unit_scale
		# Owned by the edited scene, so the probes are saved with it.
		if owner_node:
			node.owner = owner_node
	print("lpnnd: %d light probes from %s" % [data["probes"].size(), probe_file])
