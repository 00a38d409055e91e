// Hot reload of lpnnd probe files in the Unity editor.
//
// Put this file in an `Editor` folder. Add a LightProbeGroup to a GameObject, then use
// Tools ▸ lpnnd ▸ Watch Probe File… to pick the `<level>.probes.json` that `lpnnd --watch`
// writes next to the level. Whenever the daemon replaces the file (it renames a complete file
// into place, so a reader never sees half of one), the group's probe positions are replaced and,
// when the scene's baked LightProbes hold the same positions, their SH as well.
//
// Conventions (see the probe file's `units` and `sh_basis`):
// - positions are glTF world space in scene units; glTF is right-handed, Unity left-handed, and
//   Unity's glTF importers mirror one axis: glTFast negates X (the default here), UnityGLTF
//   negates Z. Set `Mirror` to match the importer the level came through.
// - `sh` holds 27 floats, coefficient-major RGB, of *incident radiance* in the real orthonormal
//   L2 basis, order 1, y, z, x, xy, yz, 3z²−1, xz, x²−y², no Condon–Shortley phase. Unity's
//   SphericalHarmonicsL2 has its own scaling, so rather than hard-coding constants this script
//   fits Unity's coefficients to lpnn's irradiance/π (diffuse radiance) in 26 directions through
//   SphericalHarmonicsL2.Evaluate (Unity 2019.4+), which evaluates the coefficients as Unity's
//   probe lighting does: whatever Unity's internal scaling, the result lights a diffuse surface
//   as lpnn's SH does.

using System;
using System.Collections.Generic;
using System.IO;
using UnityEditor;
using UnityEngine;
using UnityEngine.Rendering;

public static class LpnnProbeReloader
{
    public enum MirrorAxis { X, Z, None }
    public static MirrorAxis Mirror = MirrorAxis.X;

    [Serializable] class ProbeFile { public string format; public int version; public Probe[] probes; }
    [Serializable] class Probe { public float[] position; public float[] sh; }

    static string watched;
    static LightProbeGroup group;
    static DateTime lastWrite;

    [MenuItem("Tools/lpnnd/Watch Probe File...")]
    static void Watch()
    {
        group = Selection.activeGameObject ? Selection.activeGameObject.GetComponent<LightProbeGroup>() : null;
        if (group == null) { Debug.LogError("lpnnd: select a GameObject with a LightProbeGroup first"); return; }
        watched = EditorUtility.OpenFilePanel("lpnnd probe file", "", "json");
        if (string.IsNullOrEmpty(watched)) return;
        lastWrite = DateTime.MinValue;
        EditorApplication.update -= Poll;
        EditorApplication.update += Poll;
    }

    // Polling the file's time is enough (the daemon replaces it at most a few times a second) and
    // keeps all work on the main thread, where Unity's API must be called.
    static void Poll()
    {
        if (group == null || watched == null || !File.Exists(watched)) return;
        var time = File.GetLastWriteTimeUtc(watched);
        if (time == lastWrite) return;
        lastWrite = time;
        try { Apply(JsonUtility.FromJson<ProbeFile>(File.ReadAllText(watched))); }
        catch (Exception e) { Debug.LogError($"lpnnd: {watched}: {e.Message}"); }
    }

    static Vector3 ToUnity(float x, float y, float z) =>
        Mirror == MirrorAxis.X ? new Vector3(-x, y, z) : Mirror == MirrorAxis.Z ? new Vector3(x, y, -z) : new Vector3(x, y, z);

    static void Apply(ProbeFile file)
    {
        if (file.format != "lpnn-probes" || file.version != 1)
            throw new Exception($"format {file.format} version {file.version}, expected lpnn-probes version 1");
        var world = new Vector3[file.probes.Length];
        for (int i = 0; i < world.Length; i++)
            world[i] = ToUnity(file.probes[i].position[0], file.probes[i].position[1], file.probes[i].position[2]);
        var local = new Vector3[world.Length];
        for (int i = 0; i < world.Length; i++) local[i] = group.transform.InverseTransformPoint(world[i]);
        Undo.RecordObject(group, "lpnnd probe reload");
        group.probePositions = local;

        // Baked SH can be set only on probes Unity has baked; match them by position.
        var baked = LightmapSettings.lightProbes;
        if (baked == null || baked.count != world.Length)
        {
            Debug.Log($"lpnnd: {world.Length} probe positions set; bake lighting once to also receive their SH");
            return;
        }
        var index = new Dictionary<Vector3Int, int>();
        for (int i = 0; i < world.Length; i++) index[Key(world[i])] = i;
        var positions = baked.positions;
        var sh = baked.bakedProbes;
        int matched = 0;
        for (int j = 0; j < positions.Length; j++)
            if (index.TryGetValue(Key(positions[j]), out int i)) { sh[j] = ToUnitySh(file.probes[i].sh); matched++; }
        baked.bakedProbes = sh;
        Debug.Log($"lpnnd: {world.Length} probes reloaded, SH set on {matched}");
    }

    static Vector3Int Key(Vector3 p) => Vector3Int.RoundToInt(p * 1000f);

    // The 26 directions of a 3×3×3 cube's surface: enough to determine 9 coefficients.
    static readonly Vector3[] FitDirections = MakeFitDirections();
    static Vector3[] MakeFitDirections()
    {
        var d = new List<Vector3>();
        for (int x = -1; x <= 1; x++) for (int y = -1; y <= 1; y++) for (int z = -1; z <= 1; z++)
            if (x != 0 || y != 0 || z != 0) d.Add(new Vector3(x, y, z).normalized);
        return d.ToArray();
    }

    // lpnn's orthonormal basis (sh.rs), in glTF axes.
    static float[] Basis(Vector3 n)
    {
        float x = n.x, y = n.y, z = n.z;
        return new[] { 0.282095f, 0.488603f * y, 0.488603f * z, 0.488603f * x, 1.092548f * x * y, 1.092548f * y * z,
                       0.315392f * (3 * z * z - 1), 1.092548f * x * z, 0.546274f * (x * x - y * y) };
    }

    static readonly float[] BandFactor = { 1f, 2f / 3f, 0.25f }; // Â_l / π: irradiance / π from radiance

    static SphericalHarmonicsL2 ToUnitySh(float[] c)
    {
        int n = FitDirections.Length;
        // Target: diffuse radiance (irradiance / π) in each direction, per channel.
        var target = new float[3, n];
        for (int k = 0; k < n; k++)
        {
            var d = FitDirections[k];
            var gltf = Mirror == MirrorAxis.X ? new Vector3(-d.x, d.y, d.z) : Mirror == MirrorAxis.Z ? new Vector3(d.x, d.y, -d.z) : d;
            var b = Basis(gltf);
            for (int i = 0; i < 9; i++)
            {
                float f = BandFactor[i == 0 ? 0 : i < 4 ? 1 : 2] * b[i];
                for (int ch = 0; ch < 3; ch++) target[ch, k] += f * c[3 * i + ch];
            }
        }
        // Unity's response to each coefficient alone, then least squares (normal equations).
        var response = new float[9, n];
        var colors = new Color[n];
        for (int i = 0; i < 9; i++)
        {
            var unit = new SphericalHarmonicsL2();
            unit[0, i] = 1f;
            unit.Evaluate(FitDirections, colors);
            for (int k = 0; k < n; k++) response[i, k] = colors[k].r;
        }
        var result = new SphericalHarmonicsL2();
        for (int ch = 0; ch < 3; ch++)
        {
            var coeffs = SolveLeastSquares(response, target, ch, n);
            for (int i = 0; i < 9; i++) result[ch, i] = coeffs[i];
        }
        return result;
    }

    static float[] SolveLeastSquares(float[,] a, float[,] t, int ch, int n)
    {
        var m = new double[9, 10];
        for (int i = 0; i < 9; i++)
        {
            for (int j = 0; j < 9; j++) for (int k = 0; k < n; k++) m[i, j] += a[i, k] * a[j, k];
            for (int k = 0; k < n; k++) m[i, 9] += a[i, k] * t[ch, k];
        }
        for (int col = 0; col < 9; col++) // Gauss–Jordan with partial pivoting
        {
            int pivot = col;
            for (int r = col + 1; r < 9; r++) if (Math.Abs(m[r, col]) > Math.Abs(m[pivot, col])) pivot = r;
            for (int j = 0; j < 10; j++) { var tmp = m[col, j]; m[col, j] = m[pivot, j]; m[pivot, j] = tmp; }
            for (int r = 0; r < 9; r++)
            {
                if (r == col || m[col, col] == 0) continue;
                double f = m[r, col] / m[col, col];
                for (int j = col; j < 10; j++) m[r, j] -= f * m[col, j];
            }
        }
        var x = new float[9];
        for (int i = 0; i < 9; i++) x[i] = m[i, i] == 0 ? 0f : (float)(m[i, 9] / m[i, i]);
        return x;
    }
}
